"""`swarm inspect` on a synthetic recording of many chunks: everything but the verdict from the summary
section and the recorder's metadata, the verdict from a few chunks (no message iterated through);
a file whose writer was killed, read through instead, saying so; one exit code (2) from every
command for the same unreadable file. (The counts of a real run against an independent full scan:
tests/integration/test_replay.py.)"""

from __future__ import annotations

from collections import Counter
from itertools import pairwise

import mcap.reader
import mcap.writer
import numpy as np
import pytest

from agent.admm import ADMMConfig
from agent.messages import CopyMsg
from bridge.delay import DelayConfig
from sim.scenarios.trajopt import CircleSwapConfig
from swarm.cli import main as cli_main
from swarm.core.keys import SUPERVISOR, control_key, metrics_key, out_key
from swarm.core.wire import Stamper
from swarm.recorder import McapRecorder, iter_recording
from swarm.recorder.modes import Contents
from swarm.recorder.reader import Recording
from swarm.replay import inspect as insp
from swarm.run.spec import OneShot, RunSpec

RUN = "ins"
N, ITERS = 2, 30


def _metrics(i: int, t: int) -> dict:
    return {"t": t, "primal": 1.0 / (t + 1), "dual": 0.5, "stale_gl": [0], "stale_gl_src": [1 - i], "stale_lg": [0], "stale_lg_src": [1 - i],
            "solve_ms": [2.0], "rho": [0.1, 0.1], "compute_ms": 9.0, "comm_ms": 1.0, "wait_ms": 2.0, "late": False, "skipped": 0, "sent": 2 * t, "received": 2 * t}


def _write(path, finish: bool = True) -> tuple[Counter, Counter]:
    """A 2-agent trajopt run's messages, one chunk per iteration (the recorder closes one every
    second); the recorder's kinds record like the live one. Returns (kinds, topics) written."""
    plan = OneShot(scenario=CircleSwapConfig(n_agents=N, K=6), admm=ADMMConfig(d_max=0), delay=DelayConfig(0.0, 0, 0.0, 0), iterations=ITERS)
    rec = McapRecorder(path, RUN, {"record": "all"})
    up, ag = Stamper(RUN, SUPERVISOR), [Stamper(RUN, i) for i in range(N)]
    rng = np.random.default_rng(0)
    kinds, topics, t_ns = Counter(), Counter(), [1_000]

    def put(key: str, kind: str, data: bytes) -> None:
        t_ns[0] += 1_000
        rec.add(key, data, t_ns[0])
        kinds[kind] += 1
        topics[key] += 1

    put(control_key(RUN), "control", up.make("control", "all", -1, {"cmd": "setup", "config": RunSpec(plan).to_dict(), "n_agents": N}))
    put(control_key(RUN), "control", up.make("control", "all", -1, {"cmd": "start", "epoch_ns": 0, "period_ns": 200_000_000, "iterations": ITERS, "phases": [0.0, 0.5], "n_agents": N}))
    for t in range(ITERS):
        rec.flush()
        for i in range(N):
            m = CopyMsg(i, 1 - i, t, rng.normal(size=(7, 4)), rng.normal(size=(6, 2)), rng.normal(size=(7, 4)), rng.normal(size=(6, 2)), 0.1, 0.001)
            put(out_key(RUN, i, 1 - i, "lg"), "copy", ag[i].message(m))
            put(metrics_key(RUN, i), "metrics", ag[i].make("metrics", SUPERVISOR, t, _metrics(i, t)))
    contents = Contents()
    contents.kinds.update(kinds)
    for name, data in contents.metadata().items():
        rec.add_metadata(name, data)
    if finish:
        rec.finish()
    else:
        rec.flush()
    return kinds, topics


def test_inspect_reads_the_summary_and_a_few_chunks_not_the_messages(tmp_path, monkeypatch):
    path = tmp_path / "run.mcap"
    kinds, topics = _write(path)
    chunks_read = []
    real = mcap.reader.breakup_chunk
    monkeypatch.setattr(mcap.reader, "breakup_chunk", lambda chunk, **kw: chunks_read.append(chunk) or real(chunk, **kw))

    def no_scan(*a, **kw):
        raise AssertionError("inspect read the recording through")

    monkeypatch.setattr(insp, "iter_recording", no_scan)
    monkeypatch.setattr(mcap.reader.NonSeekingReader, "iter_messages", no_scan)
    r = insp.inspect_recording(path)
    assert r["read"] == "summary" and r["chunks"] >= ITERS
    assert len(chunks_read) <= 3, f"read {len(chunks_read)} of {r['chunks']} chunks"  # the setup's chunk and the newest ones
    assert r["kinds"] == dict(sorted(kinds.items())) and r["kinds_from"] == "recorder"
    assert {c["topic"]: c["count"] for c in r["channels"]} == topics
    assert r["messages"] == sum(topics.values()) and r["raw_messages"] == sum(topics.values())
    assert r["config"]["n_agents"] == N and r["config"]["iterations"] == ITERS and r["config"]["period_ms"] == 200.0
    assert r["success"] is None and "no final plan" in r["note"] and r["finals"] == "0/2"
    # the hook sees every chunk a read goes through: reading the messages takes them all
    chunks_read.clear()
    assert sum(1 for _ in Recording.messages(insp.open_recording(path))) == r["messages"]
    assert len(chunks_read) == r["chunks"]


def test_a_killed_file_is_read_through_and_says_so(tmp_path, capsys):
    done = tmp_path / "done.mcap"
    kinds, topics = _write(done)
    path = tmp_path / "killed.mcap"
    _write(path, finish=False)  # a kill now: every chunk closed, no summary section
    assert insp.needs_scan(path) and not insp.needs_scan(done)
    seen = []
    r = insp.inspect_recording(path, lambda pos, size: seen.append((pos, size)))
    assert r["read"] == "scan" and "swarm recover" in r["note_scan"]
    assert r["kinds"] == dict(sorted(kinds.items()))  # counted here from the messages themselves
    assert {c["topic"]: c["count"] for c in r["channels"]} == topics == Counter(m.topic for m in iter_recording(path))
    assert r["config"]["n_agents"] == N and "no final plan" in r["note"]
    assert seen and seen[-1][0] == seen[-1][1] == path.stat().st_size  # progress: bytes read of the file
    assert all(a[0] <= b[0] for a, b in pairwise(seen))
    assert cli_main(["inspect", str(path)]) == 2  # the report, then the code swarm replay gives the file
    out, err = capsys.readouterr()
    assert "no summary section: read through" in out
    assert len(err.strip().splitlines()) == 1 and "no summary section" in err and "swarm recover" in err


def _damage_chunk(path, k: int) -> tuple[int, int]:
    """Chunk k's zstd stream made unreadable (its magic zeroed); returns the (first, last) log
    times of the messages it held."""
    with open(path, "rb") as fh:
        ci = mcap.reader.make_reader(fh).get_summary().chunk_indexes[k]
    assert ci.compression == "zstd"
    with open(path, "r+b") as fh:
        fh.seek(ci.chunk_start_offset + ci.chunk_length - ci.compressed_size)
        fh.write(b"\0\0\0\0")
    return ci.message_start_time, ci.message_end_time


def _unreadable(tmp_path, kind: str):
    path = tmp_path / f"{kind}.mcap"
    if kind == "cut":
        _write(path, finish=False)
    elif kind == "damaged":
        _write(path)
        _damage_chunk(path, 0)  # the chunk of the setup, which every command reads
    else:  # an MCAP file of something else: no run in it
        with open(path, "wb") as fh:
            w = mcap.writer.Writer(fh)
            w.start()
            w.add_message(w.register_channel("x", "json", 0), 1, b"{}", 1)
            w.finish()
    return path


@pytest.mark.parametrize("kind", ["cut", "damaged", "foreign"])
def test_every_command_that_reads_a_recording_gives_one_code_for_an_unreadable_file(tmp_path, capsys, kind):
    # swarm inspect once said "success unknown" and exited 0 for a cut file swarm replay refused
    # with 2; a damaged chunk crashed swarm replay with a traceback (exit 1)
    path = _unreadable(tmp_path, kind)
    lines = {}
    for cmd in (["inspect"], ["inspect", "--json"], ["replay", "--summary"], ["replay", "--plot", str(tmp_path / "plots")], ["replay", "--render", str(tmp_path / "x.gif")]):
        assert cli_main([*cmd, str(path)]) == 2, cmd
        err = capsys.readouterr().err.strip().splitlines()
        assert err and err[-1].startswith("error: "), (cmd, err)
        lines[" ".join(cmd[:2])] = err[-1]
    assert len(set(lines.values())) == 1, lines  # the same words for the same file
    assert str(path) in lines["inspect"]


def test_recover_skips_a_damaged_chunk_and_keeps_the_rest(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    _write(path)
    every = list(iter_recording(path))
    lo, hi = _damage_chunk(path, 5)  # an iteration's chunk: its channels were declared before it
    kept = [m for m in every if not lo <= m.log_time <= hi]
    assert cli_main(["recover", str(path), "-o", str(tmp_path / "fixed.mcap")]) == 0
    assert "1 damaged chunk skipped" in capsys.readouterr().out
    fixed = list(iter_recording(tmp_path / "fixed.mcap"))
    assert [(m.topic, m.log_time) for m in fixed] == [(m.topic, m.log_time) for m in kept] and len(kept) < len(every)
    assert insp.inspect_recording(tmp_path / "fixed.mcap")["unreadable"] is None
