"""The recorder as a real process on loopback: kill -9 mid-run then `swarm recover` keeps every message
of every completed chunk (and `swarm inspect` reads the killed file through, saying so); it keeps up
with the traffic of 32 agents without losing a message; files that are not MCAP, or cut short before
any complete record, get a one-line error and exit code 2.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import time
from collections import Counter
from pathlib import Path

import numpy as np
import zenoh
import zstandard

from agent.messages import ConsensusMsg, CopyMsg
from swarm.cli import main as cli_main
from swarm.core.keys import PROXY, SUPERVISOR, control_key, decision_key, in_key, metrics_key, out_key
from swarm.core.transport import router_config
from swarm.core.wire import Stamper
from swarm.recorder import iter_recording
from swarm.recorder.reader import ARRIVAL
from swarm.run.spec import RunSpec
from tests.integration.util import Proc, free_port, wait_for

MAGIC = b"\x89MCAP0\r\n"


def complete_chunk_messages(path: Path) -> tuple[list[bytes], int]:
    """Messages of every complete chunk, parsed here from the MCAP byte layout (not with the mcap library)."""
    buf = path.read_bytes()
    assert buf[:8] == MAGIC
    pos, out, chunks = 8, [], 0
    while pos + 9 <= len(buf):
        op, n = buf[pos], struct.unpack_from("<Q", buf, pos + 1)[0]
        body = buf[pos + 9 : pos + 9 + n]
        if len(body) < n:
            break  # the torn record
        pos += 9 + n
        if op == 0x06:  # Chunk: start, end, uncompressed size, crc, compression, records
            usize = struct.unpack_from("<Q", body, 16)[0]
            clen = struct.unpack_from("<I", body, 28)[0]
            comp = body[32 : 32 + clen].decode()
            rlen = struct.unpack_from("<Q", body, 32 + clen)[0]
            recs = body[40 + clen : 40 + clen + rlen]
            recs = zstandard.ZstdDecompressor().decompress(recs, max_output_size=usize) if comp == "zstd" else recs
            chunks += 1
            q = 0
            while q < len(recs):
                iop, m = recs[q], struct.unpack_from("<Q", recs, q + 1)[0]
                if iop == 0x05:  # Message: channel u16, sequence u32, log_time u64, publish_time u64, data
                    out.append(recs[q + 9 + 22 : q + 9 + m])
                q += 9 + m
    return out, chunks


def _recorder(ep: str, run: str, out: Path, *extra: str) -> Proc:
    return Proc(["-m", "swarm.recorder.node", "--connect", ep, "--run", run, "--out", str(out), *extra])


def _wait_recorder(s: zenoh.Session, run: str) -> None:
    seen: list = []
    sub = s.liveliness().declare_subscriber(f"swarm/{run}/roster/recorder", lambda smp: seen.append(smp), history=True)
    wait_for(lambda: bool(seen), 30, "the recorder's roster token")
    sub.undeclare()


def test_kill_9_then_recover_keeps_every_completed_chunk(tmp_path, capsys):
    run, ep = "killed", f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "run.mcap"
    rng = np.random.default_rng(1)
    with zenoh.open(router_config(ep)) as s:
        rec = _recorder(ep, run, path, "--flush-s", "0.2", "--no-viz")
        try:
            _wait_recorder(s, run)
            st = Stamper(run, 0)
            pubs = {d: s.declare_publisher(out_key(run, 0, d, "lg"), congestion_control=zenoh.CongestionControl.BLOCK) for d in (1, 2)}
            sent: list[bytes] = []
            for k in range(400):  # random arrays do not compress: ~1.6 MB, several size-closed chunks
                d = 1 + k % 2
                m = CopyMsg(0, d, k, rng.normal(size=(41, 4)), rng.normal(size=(40, 2)), rng.normal(size=(41, 4)), rng.normal(size=(40, 2)), 0.1, 0.001)
                data = st.message(m)
                pubs[d].put(data)
                sent.append(data)
                if k == 250:  # mid-run: once chunks are on disk, kill while messages still flow
                    wait_for(lambda: path.stat().st_size >= len(MAGIC) and complete_chunk_messages(path)[1] >= 3, 20, "three completed chunks")
                if k == 300:
                    os.kill(rec.p.pid, signal.SIGKILL)
            assert rec.wait(10) == -signal.SIGKILL
        finally:
            rec.kill_tree()
    kept, chunks = complete_chunk_messages(path)
    assert chunks >= 3
    # the killed file has no summary: inspect reads it through, says so in one line on stderr and
    # exits 2 (as swarm replay does for the file)
    assert cli_main(["inspect", str(path), "--json"]) == 2
    out, err = capsys.readouterr()
    assert len(err.strip().splitlines()) == 1 and "no summary section" in err and "swarm recover" in err
    scanned = json.loads(out)
    assert scanned["read"] == "scan" and scanned["kinds"]["copy"] == sum(1 for d in kept if d[:1] != b"\x82")
    out = tmp_path / "fixed.mcap"
    assert cli_main(["recover", str(path), "-o", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    got = [m for m in iter_recording(out)]
    data = [m.data for m in got if m.fmt == "envelope"]
    # every message of every completed chunk, in order; they are the first ones published
    assert data == [d for d in kept if d[:1] != b"\x82"]  # liveliness events are 2-key maps, envelopes 9-key
    assert len(got) == len(kept)
    assert data == sent[: len(data)] and 0 < len(data) < 301
    assert line.startswith(f"recovered {len(kept)} messages in {chunks} chunks")
    # finished now; this run had no supervisor, so no setup: the report, and 2 as from swarm replay
    assert cli_main(["inspect", str(out), "--json"]) == 2
    r = json.loads(capsys.readouterr().out)
    assert r["run"] == run and r["kinds"]["copy"] == len(data)
    assert r["read"] == "summary" and "no setup message" in r["unreadable"]


def test_recorder_keeps_up_with_32_agents(tmp_path):
    """Three iterations of the message mix of 32 all-to-all agents, sent in bursts; nothing may be lost."""
    from agent.admm import ADMMConfig
    from bridge.delay import DelayConfig
    from sim.scenarios.trajopt import CircleSwapConfig
    from swarm.run.spec import OneShot

    run, ep, N, iters = "swarm32", f"tcp/127.0.0.1:{free_port()}", 32, 3
    path = tmp_path / "run.mcap"
    plan = OneShot(scenario=CircleSwapConfig(n_agents=N), admm=ADMMConfig(d_max=0), delay=DelayConfig(0.0, 0, 0.0, 0))
    K = plan.scenario.K
    rng = np.random.default_rng(2)
    x, u = rng.normal(size=(K + 1, 4)), rng.normal(size=(K, 2))
    sent: Counter = Counter()
    with zenoh.open(router_config(ep)) as s:
        rec = _recorder(ep, run, path)
        try:
            _wait_recorder(s, run)
            pubs: dict[str, zenoh.Publisher] = {}

            def put(key: str, data: bytes) -> None:
                p = pubs.get(key) or pubs.setdefault(key, s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK))
                p.put(data)
                sent[key] += 1

            up = Stamper(run, SUPERVISOR)
            put(control_key(run), up.make("control", "all", -1, {"cmd": "setup", "config": RunSpec(plan).to_dict(), "n_agents": N}))
            st = {i: Stamper(run, i) for i in range(N)}
            px = Stamper(run, PROXY)
            t0 = time.monotonic()
            for t in range(iters):
                for i in range(N):
                    for j in range(N):
                        if i == j:
                            continue
                        m = st[i].message(CopyMsg(i, j, t, x, u, x, u, 0.1, 0.001))
                        put(out_key(run, i, j, "lg"), m)
                        put(decision_key(run, i, j, "lg"), px.make("decision", "all", t, {"round": "lg", "src": i, "dst": j, "it": t, "delay": 0, "dropped": False}))
                        put(in_key(run, j, i, "lg"), m)
                for i in range(N):
                    for j in range(N):
                        if i == j:
                            continue
                        m = st[i].message(ConsensusMsg(i, j, t, x, u))
                        put(out_key(run, i, j, "gl"), m)
                        put(decision_key(run, i, j, "gl"), px.make("decision", "all", t, {"round": "gl", "src": i, "dst": j, "it": t, "delay": 0, "dropped": False}))
                        put(in_key(run, j, i, "gl"), m)
                for i in range(N):
                    nb = [j for j in range(N) if j != i]
                    put(metrics_key(run, i), st[i].make("metrics", SUPERVISOR, t, {
                        "t": t, "primal": 1.0, "dual": 0.5, "stale_gl": [0] * (N - 1), "stale_gl_src": nb, "stale_lg": [0] * (N - 1), "stale_lg_src": nb,
                        "solve_ms": [3.0], "rho": [0.1] * N, "compute_ms": 10.0, "comm_ms": 1.0, "wait_ms": 5.0, "late": False, "skipped": 0, "sent": 0, "received": 0}))
            publish_s = time.monotonic() - t0
            put(control_key(run), up.make("control", "all", -1, {"cmd": "finish", "reason": "test"}))
            assert rec.wait(60) == 0, rec.text
        finally:
            rec.kill_tree()
    stats = json.loads(next(ln for ln in rec.lines if ln.startswith('{"recorder"')))["recorder"]
    recorded = [m for m in iter_recording(path) if m.fmt in ("envelope", ARRIVAL)]
    got = Counter(m.topic for m in recorded)
    # every `in` repeats its `out` byte for byte: kept as an arrival (a reference), not a second copy
    assert all((m.fmt == ARRIVAL) == ("/in/" in m.topic) for m in recorded)
    n_sent = sum(sent.values())
    assert n_sent == 1 + iters * (6 * N * (N - 1) + N) + 1
    assert got == sent, "the recorder lost or duplicated messages"
    assert stats["recorded"] == n_sent + sum(1 for m in iter_recording(path) if m.fmt == "liveliness")
    assert stats["viz_errors"] == 0 and stats["viz_messages"] >= iters * (N + N * (N - 1))
    print(f"32 agents: {n_sent} messages in {publish_s:.1f} s published, all recorded; recorder CPU {stats['cpu_s']:.1f} s, max backlog {stats['max_backlog']}")


def test_not_mcap_and_empty_files_are_one_line_errors(tmp_path, capsys):
    bad = tmp_path / "notes.txt"
    bad.write_text("hello\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    head = tmp_path / "head.mcap"
    head.write_bytes(MAGIC + b"\x01\x00")
    for args, frag in (
        (["inspect", str(bad)], "not an MCAP file"),
        (["replay", str(bad), "--summary"], "not an MCAP file"),
        (["inspect", str(empty)], "empty file"),
        (["inspect", str(head)], "truncated"),
        (["inspect", str(tmp_path / "missing.mcap")], "no such file"),
        (["recover", str(bad)], "not an MCAP file"),
    ):
        assert cli_main(args) == 2, args
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("error: ") and frag in err, (args, err)
