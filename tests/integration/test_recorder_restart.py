"""A recorder killed with SIGKILL mid-run is restarted by `swarm up`: the run completes, the new
recorder writes the continuation file run.1.mcap, and the messages published while no recorder
was subscribed (and those the dead one held unwritten) are exactly the seq gaps that summary.json
counts (messages.seq.missing); an independent subscriber that saw every message of the run tells
which ones they were. `swarm inspect`, `replay --summary` / `--plot` and `recover` read
run.mcap + run.1.mcap as one recording."""

from __future__ import annotations

import json
import os
import signal
import threading

import zenoh

from swarm.cli import main as cli_main
from swarm.core.transport import client_config
from swarm.core.wire import decode
from swarm.recorder.reader import is_finished, open_recording
from swarm.recorder.seqs import SeqTally, seq_report
from swarm.replay.inspect import inspect_recording
from tests.integration.util import Proc, free_port, parse_pids, wait_for


def _ident(key: str, data: bytes, run: str) -> tuple[str, int] | None:
    """(source incarnation, seq) of a message the seq tally counts, else None (as SeqTally.add)."""
    if key.split("/")[2] == "in":
        return None
    env = decode(data, run=run, key=key)
    return SeqTally.source(env.src, env.seq)


def test_recorder_killed_mid_run_is_restarted_and_the_loss_counted(tmp_path, capsys):
    run = "reckill"
    out = tmp_path / run
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = Proc(["-m", "swarm.cli", "up", "--listen", ep, "--run", run, "--out", str(out), "--agents", "3", "--iterations", "10", "--horizon", "12", "--period-ms", "400"])
    seen: dict[tuple[str, int], str] = {}  # what the independent observer received: (source, seq) -> key
    lock = threading.Lock()
    killed = threading.Event()
    try:
        pids = parse_pids(p.wait_line("pids:", 60))

        def on(sample) -> None:
            key, data = str(sample.key_expr), sample.payload.to_bytes()
            ident = _ident(key, data, run)
            if key.endswith("/control") and decode(data, run=run, key=key).payload.get("cmd") == "verdict":
                return  # the judgement of the recording, sent once it is written: never in it
            if ident is not None:
                with lock:
                    seen[ident] = key
            # kill while the agents iterate: metrics, copies and decisions flow every period
            if not killed.is_set() and "/metrics/" in key and decode(data, run=run, key=key).kind == "metrics" and decode(data, run=run, key=key).payload["t"] >= 2:
                killed.set()
                os.kill(pids["recorder"], signal.SIGKILL)

        with zenoh.open(client_config(ep)) as s:
            sub = s.declare_subscriber(f"swarm/{run}/**", on)
            wait_for(killed.is_set, 60, "iteration 2's metrics")
            line = p.wait_line("restarted recorder:", 30)
            rc = p.wait(90)
            sub.undeclare()
    finally:
        p.kill_tree()
    assert rc in (0, 1), p.text  # completed (1: the short plan misses its goals)
    assert f"pid {pids['recorder']} killed by SIGKILL" in line and "run.1.mcap" in line
    first, cont = out / "run.mcap", out / "run.1.mcap"
    assert cont.exists() and is_finished(cont)
    assert is_finished(first), "the supervisor repairs the killed recorder's file"
    s = json.loads((out / "summary.json").read_text())
    seq = s["messages"]["seq"]
    assert s["restarts"] == {"recorder": 1} and seq["files"] == 2

    # from the recording alone (both parts): every tallied message, and the gaps in each source's seqs
    rec = open_recording(first)
    assert rec.parts == [first, cont]
    recorded: set[tuple[str, int]] = set()
    recorded_out = 0
    for m in rec.messages():
        if m.fmt == "envelope" and (ident := _ident(m.topic, m.data, run)) is not None:
            recorded.add(ident)
            recorded_out += "/out/" in m.topic
    assert sum(1 for m in rec.messages() if m.fmt == "envelope") == sum(c.count for c in rec.channels if c.fmt == "envelope")
    gaps = {(w, n) for w in {w for w, _ in recorded} for n in range(1, max(k for v, k in recorded if v == w) + 1)} - recorded
    lost = set(seen) - recorded
    # the seq tally counts exactly the messages the observer saw and the recording lacks
    assert len(gaps) == seq["missing"] > 0, (len(gaps), seq)
    assert gaps == lost, (sorted(gaps - lost)[:10], sorted(lost - gaps)[:10])
    assert seq["duplicates"] == 0
    # the publishers' own count: every agent message sent is recorded or among the lost
    lost_out = sum(1 for ident in lost if "/out/" in seen[ident])
    assert recorded_out + lost_out == s["messages"]["sent"] > 0, (recorded_out, lost_out, s["messages"]["sent"])
    assert {k.split("/")[2] for k in (seen[i] for i in lost)} >= {"metrics"}, "iterations ran while no recorder listened"

    # the recomputed summary equals the live one; plots, inspect and recover read both parts
    again = tmp_path / "again.json"
    assert cli_main(["replay", str(first), "--summary-out", str(again)]) == 0
    assert json.loads(again.read_text()) == s
    assert cli_main(["replay", str(first), "--plot", str(tmp_path / "plots")]) == 0
    assert any(f.suffix == ".png" for f in (tmp_path / "plots").iterdir())
    r = inspect_recording(first)
    assert r["parts"] == [str(first), str(cont)] and r["raw_messages"] == sum(c.count for c in rec.channels if c.fmt != "viz")
    assert cli_main(["inspect", str(first)]) == 0
    capsys.readouterr()
    fixed = tmp_path / "fixed.mcap"
    assert cli_main(["recover", str(first), "-o", str(fixed)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and all(ln.startswith("recovered ") for ln in lines), lines
    assert (tmp_path / "fixed.1.mcap").exists()
    assert seq_report(fixed, run) == seq
    print(f"recorder kill -9: {len(lost)} messages lost ({lost_out} agent messages), counted missing {seq['missing']}; {len(recorded)} recorded in 2 files")
