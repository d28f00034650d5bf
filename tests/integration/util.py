"""Helpers of the deployment tests: free loopback ports, waiting with deadlines, process trees."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from swarm.core.transport import free_loopback_port as free_port

REPO = Path(__file__).resolve().parents[2]


def wait_for(cond, timeout: float, what: str, poll: threading.Event | None = None) -> None:
    """Block until cond() holds; fails the test after `timeout` seconds (never a fixed sleep)."""
    ev = poll or threading.Event()
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        ev.wait(0.02)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purposes
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


class Proc:
    """A subprocess whose stdout lines are collected by a thread, so tests can wait on them."""

    def __init__(self, args: list[str], env: dict | None = None, prefix: tuple[str, ...] = (), cwd: Path | None = None) -> None:
        """`prefix`: a command that runs the interpreter, e.g. ("ip", "netns", "exec", NS); `cwd`:
        where it runs (default: the repository)."""
        e = dict(os.environ)
        e["PYTHONPATH"] = str(REPO)
        e.update(env or {})
        self.p = subprocess.Popen([*prefix, sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=cwd or REPO, env=e, text=True, bufsize=1)
        self.lines: list[str] = []
        self._q: queue.Queue = queue.Queue()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))
        self.p.stdout.close()

    def wait_line(self, prefix: str, timeout: float) -> str:
        found: list[str] = []

        def cond():
            found[:] = [ln for ln in self.lines if ln.startswith(prefix)]
            return bool(found) or self.p.poll() is not None and not self._t.is_alive()

        wait_for(cond, timeout, f"a line starting with {prefix!r}; got:\n" + "\n".join(self.lines[-20:]))
        if not found:
            raise AssertionError(f"process ended without {prefix!r}:\n" + "\n".join(self.lines[-30:]))
        return found[0]

    def wait(self, timeout: float) -> int:
        rc = self.p.wait(timeout=timeout)
        self._t.join(timeout=5)
        return rc

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def kill_tree(self, pids: list[int] = ()) -> None:
        for pid in [self.p.pid, *pids]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        try:
            self.p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass


def start_up(tmp_path: Path, run: str, *args: str, env: dict | None = None) -> tuple[Proc, str, str]:
    """`swarm up` of run `run` on a free loopback port, writing to tmp_path/run: the process, its
    endpoint and its output folder. `env`: e.g. `keyed()`, the run's key known to the test."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / run
    return Proc(["-m", "swarm.cli", "up", "--listen", ep, "--run", run, "--out", str(out), *args], env=env), ep, str(out)


def keyed() -> dict[str, str]:
    """An environment that gives `swarm up` (and a joiner, or a test's own session) one run key,
    which the test then also knows (swarm/core/seal.py)."""
    from swarm.core.seal import KEY_ENV, RunKey

    return {KEY_ENV: RunKey.new().hex}


def up_side_by_side(root: Path, runs: dict[str, list[str]], timeout: float) -> dict[str, Path]:
    """`swarm up` runs started together (run id = name, folder root/name, each on its own loopback
    port), every one waited for and asserted to complete (exit 0 or 1); name -> output folder."""
    procs = {}
    try:
        for name, args in runs.items():
            procs[name] = (root / name, Proc(["-m", "swarm.cli", "up", "--listen", f"tcp/127.0.0.1:{free_port()}", "--run", name, "--out", str(root / name), *args]))
        for _, (_, p) in procs.items():
            rc = p.wait(timeout)
            assert rc in (0, 1), p.text
    except Exception:
        for _, p in procs.values():
            p.kill_tree()
        raise
    return {name: out for name, (out, _) in procs.items()}


def finish(p: Proc, timeout: float) -> int:
    """The exit code of `p`; a process (tree) not done within `timeout` s is killed and the test fails."""
    try:
        return p.wait(timeout)
    except Exception:
        p.kill_tree()
        raise


def envelopes(mcap: Path, run: str) -> list:
    """Every envelope of a recording, decoded and validated: (topic, log time, envelope)."""
    from swarm.core.wire import decode
    from swarm.recorder import iter_recording

    return [(m.topic, m.log_time, decode(m.data, run=run, key=m.topic)) for m in iter_recording(mcap) if m.fmt == "envelope"]


def recomputed_summary(run_dir: Path, capsys) -> tuple[dict, dict]:
    """`swarm replay --summary-out` of run_dir/run.mcap, checked to equal the live summary.json key
    for key and value for value (and to say so); returns (live, recomputed)."""
    from swarm.cli import main as cli_main

    live = json.loads((run_dir / "summary.json").read_text())
    out = run_dir / "recomputed.json"
    assert cli_main(["replay", str(run_dir / "run.mcap"), "--summary-out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "equals" in err, err
    again = json.loads(out.read_text())
    assert json.dumps(again, sort_keys=True) == json.dumps(live, sort_keys=True)
    return live, again


def parse_pids(line: str) -> dict[str, int]:
    """`pids: recorder=1 proxy=2 agent-0=3 ... (supervisor/router 9)` -> {role: pid}."""
    out = {}
    for tok in line.replace(",", " ").split():
        if "=" in tok:
            k, v = tok.split("=", 1)
            v = v.strip("()")
            if v.isdigit():
                out[k] = int(v)
    return out


def foxglove_scenes(port: int, timeout: float, frames: int = 1, until=None, to_close: bool = False) -> tuple[dict, list]:
    """A Foxglove WebSocket client on 127.0.0.1:port (connecting until the server listens): the
    channels its `advertise` lists by topic, then, subscribed to /viz/scene, the scene updates it
    receives as (subscription id, log time ns, SceneUpdate), until it has `frames` of them (and
    `until(updates)` holds, if given), or with `to_close` until the server closes (the run ended).
    Fails the test after `timeout` seconds."""
    import struct

    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    deadline = time.monotonic() + timeout
    while True:
        try:
            # the SDK's server (0.30) speaks foxglove.sdk.v1 and refuses foxglove.websocket.v1 alone
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"], open_timeout=2)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise AssertionError(f"no Foxglove server on port {port} within {timeout} s") from None
            threading.Event().wait(0.1)
    left = lambda: max(0.1, deadline - time.monotonic())
    with ws:
        chans: dict = {}
        while "/viz/scene" not in chans:
            m = ws.recv(timeout=left())
            if isinstance(m, str) and json.loads(m)["op"] == "advertise":
                chans.update({c["topic"]: c for c in json.loads(m)["channels"]})
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": chans["/viz/scene"]["id"]}]}))
        got: list = []
        while to_close or len(got) < frames or (until is not None and not until(got)):
            try:
                m = ws.recv(timeout=left())
            except ConnectionClosed:
                if to_close:
                    break
                raise
            if isinstance(m, str):
                d = json.loads(m)
                if d["op"] == "advertise":
                    chans.update({c["topic"]: c for c in d["channels"]})
            elif m[0] == 0x01:  # message data: op, subscription id (u32 LE), log time (u64 LE), payload
                sid, t = struct.unpack_from("<IQ", m, 1)
                got.append((sid, t, SceneUpdate.FromString(m[13:])))
    return chans, got
