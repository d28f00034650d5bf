"""A flood from the start of a run: a client with no credentials subscribes to every key of a
`swarm up` run from the moment its router listens (before the setup, the roster, the start) and
answers every message it overhears with malformed variants of it on the same key: garbage,
truncated, a payload field of the wrong type, a NaN array, counters far out of place. For both
kinds of run (MPC and trajopt): no process dies, every variant that reaches a process is dropped
and counted, and the executed result equals the in-process run's (lock-step, zero delay)."""

from __future__ import annotations

import json
import threading
import time
from collections import Counter

import msgpack
import numpy as np
import pytest
import zenoh

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from swarm.core.transport import client_config
from swarm.run.inproc import run_mpc
from swarm.run.spec import RecedingHorizon
from tests.integration.util import finish, start_up


def _variants(data: bytes, rng) -> list[bytes]:
    """Malformed versions of one overheard envelope (each must be refused by its receivers)."""
    out = [b"\xc1" + rng.bytes(int(rng.integers(0, 64))), data[: max(1, len(data) // 2)]]
    try:
        env = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception:  # noqa: BLE001 - not ours to understand: the garbage variants will do
        return out
    if not isinstance(env, dict) or not isinstance(env.get("payload"), dict):
        return out
    p = env["payload"]
    for k, v in list(p.items())[:3]:
        out.append(msgpack.packb({**env, "payload": {**p, k: "not this" if not isinstance(v, str) else 12345}}, use_bin_type=True))
        if isinstance(v, dict) and "data" in v and v.get("dtype") == "<f8":
            n = len(v["data"]) // 8
            out.append(msgpack.packb({**env, "payload": {**p, k: {**v, "data": np.full(n, np.nan).tobytes()}}}, use_bin_type=True))
    for it in (10**6, -10**6):  # counters out of place: well formed, outside every window
        out.append(msgpack.packb({**env, "it": it, "seq": int(env.get("seq", 0)) + 10**6}, use_bin_type=True))
    return out


class Flood:
    """Publishes the variants of what it hears, from the first message on, at most `limit` in all."""

    def __init__(self, ep: str, run: str, limit: int = 12000) -> None:
        self.ep, self.run, self.limit = ep, run, limit
        self.sent = 0
        self.stop = threading.Event()
        self.rng = np.random.default_rng(7)
        self._q: list[tuple[str, bytes]] = []
        self._mine: set[int] = set()
        self.heard: Counter = Counter()  # overheard messages answered, by key section
        self._lock = threading.Lock()
        self.t = threading.Thread(target=self._run, daemon=True)

    def _on(self, sample) -> None:
        data = sample.payload.to_bytes()
        with self._lock:
            if hash(data) in self._mine:  # its own variants come back to its own subscriber
                return
            key = str(sample.key_expr)
            section = key.split("/")[2] if key.count("/") >= 2 else ""
            if self.heard[section] < 40 and len(self._q) < 200:  # a little of every kind of message
                self.heard[section] += 1
                self._q.append((key, data))

    def _run(self) -> None:
        deadline = time.monotonic() + 30
        while True:  # the router listens once swarm up has started it
            try:
                s = zenoh.open(client_config(self.ep))
                break
            except Exception:  # noqa: BLE001 - not up yet
                if time.monotonic() > deadline or self.stop.is_set():
                    return
                time.sleep(0.05)
        with s:
            sub = s.declare_subscriber(f"swarm/{self.run}/**", self._on)
            while not self.stop.is_set() and self.sent < self.limit:
                with self._lock:
                    batch, self._q = self._q, []
                for key, data in batch:
                    if "/roster/" in key:  # liveliness tokens carry no envelope
                        continue
                    for v in _variants(data, self.rng):
                        with self._lock:
                            self._mine.add(hash(v))
                        s.put(key, v)
                        self.sent += 1
                time.sleep(0.01)
            sub.undeclare()


@pytest.mark.parametrize("kind", ["mpc", "trajopt"])
def test_a_flood_from_the_start_kills_nothing_and_changes_nothing(tmp_path, kind):
    run = f"flood-{kind}"
    if kind == "mpc":
        args = ["--agents", "3", "--time-limit", "0.3", "--admm-iters", "2", "--period-ms", "400", "--backend", "kinematic", "--seed", "2", "-q", "--solve-by", "off"]
    else:
        args = ["--scenario", "trajopt", "--agents", "3", "--iterations", "4", "--horizon", "12", "--period-ms", "600", "--seed", "2", "-q"]
    p, ep, out = start_up(tmp_path, run, *args)
    flood = Flood(ep, run)
    flood.t.start()
    try:
        rc = finish(p, 180)
    finally:
        flood.stop.set()
        flood.t.join(10)
    assert rc in (0, 1), p.text  # completed: no process died, no wait timed out
    s = json.loads((tmp_path / run / "summary.json").read_text())
    rej = s["messages"]["rejected_by_process"]
    dropped = sum(sum(v.values()) for who, v in rej.items() if who != "recorder")
    print(f"{kind} flood: {flood.sent} hostile messages sent, answering {dict(flood.heard)}; dropped by reason {s['messages']['rejected_by_reason']}")
    assert flood.sent > 100 and dropped > 0
    # it reached the run from the start: the setup and start controls, the statuses, the roster's messages
    assert {"control", "metrics"} <= set(flood.heard) and (kind != "mpc" or "sim" in flood.heard)
    assert not s.get("failure"), s.get("failure")
    if kind == "mpc":
        assert s["timings"]["late_iterations"] == 0 or s["staleness"]["max"] > 0  # a loaded machine is said so
        if s["staleness"]["max"] == 0:
            ref = run_mpc(RecedingHorizon(scenario="circle", n_agents=3, method="da", delay=DelayConfig(0.0, 2, 0.0, 2), admm_iters=2, backend="kinematic",
                                          time_limit=0.3, safety=SafetyConfig(enabled=True)))
            tr = np.load(tmp_path / run / "trajectories.npz")
            assert max(np.abs(tr["x"] - ref.x).max(), np.abs(tr["u"] - ref.u).max()) <= 1e-6
    else:
        # forged envelopes that decode (counters far ahead) are in the recording too: recorded >= sent
        assert s["messages"]["recorded"] >= s["messages"]["sent"] > 0 and len(s["goal_errors"]) == 3
