"""A proxy killed with SIGKILL mid-run is restarted by `swarm up`: the run completes, and the
messages lost with it are counted (messages.not_delivered) and equal what the recording shows
was sent but never forwarded; the recorder's seq tally tells the two proxy incarnations apart."""

from __future__ import annotations

import json
import os
import signal
import threading

import zenoh

from swarm.cli import main as cli_main
from swarm.core.transport import client_config
from swarm.core.wire import decode
from swarm.recorder import iter_recording
from swarm.recorder.reader import arrival
from tests.integration.util import Proc, free_port, parse_pids, wait_for


def test_proxy_killed_mid_run_is_restarted_and_the_loss_counted(tmp_path, capsys):
    run = "proxykill"
    out = tmp_path / run
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = Proc(["-m", "swarm.cli", "up", "--listen", ep, "--run", run, "--out", str(out), "--agents", "3", "--iterations", "10", "--horizon", "12", "--period-ms", "400"])
    killed = threading.Event()
    try:
        pids = parse_pids(p.wait_line("pids:", 60))

        def on_copy(sample) -> None:
            # kill while an iteration's messages are on their way: the copies sent now and the
            # consensus messages that follow within the period find no proxy
            if not killed.is_set() and decode(sample.payload.to_bytes(), run=run, key=str(sample.key_expr)).it >= 2:
                killed.set()
                os.kill(pids["proxy"], signal.SIGKILL)

        with zenoh.open(client_config(ep)) as s:
            sub = s.declare_subscriber(f"swarm/{run}/out/*/*/lg", on_copy)
            wait_for(killed.is_set, 60, "iteration 2's copies")
            sub.undeclare()
        line = p.wait_line("restarted proxy:", 30)
        rc = p.wait(90)
    finally:
        p.kill_tree()
    assert rc in (0, 1), p.text  # completed (1: the plan itself misses its goals)
    assert f"pid {pids['proxy']} killed by SIGKILL" in line
    s = json.loads((out / "summary.json").read_text())
    m = s["messages"]
    assert s["restarts"] == {"proxy": 1}
    # from the recording alone: agent messages sent on out/ that never came back on in/
    outs, ins = set(), set()
    for r in iter_recording(out / "run.mcap"):
        a = arrival(r)  # a delivery: an arrival header, or recorded in full when seen before its `out`
        if a is not None:
            ins.add((a.round, a.src, a.dst, a.it))
        elif r.fmt == "envelope" and f"/{run}/out/" in r.topic:
            e = decode(r.data, run=run, key=r.topic)
            outs.add((r.topic.rsplit("/", 1)[-1], e.src, e.dst, e.it))
    lost = outs - ins
    assert len(outs) == m["sent"] and ins <= outs
    assert m["dropped_by_proxy"] == 0 and len(lost) == m["not_delivered"] > 0, (sorted(lost), m["seq"], m)
    assert m["received"] == len(ins)  # what was forwarded, the agents took in
    # the recorder lost nothing; each proxy incarnation counted its own seq from 1
    seq = m["seq"]
    assert seq["missing"] == 0 and {"proxy", "proxy#1"} <= set(seq["per_source"]), seq
    # a new proxy takes longer to start than one period: some iteration's messages fell in the gap
    assert s["staleness"]["max"] >= 1
    # the summary recomputed from the MCAP equals the live one, restart and loss included
    again = tmp_path / "again.json"
    assert cli_main(["replay", str(out / "run.mcap"), "--summary-out", str(again)]) == 0
    assert json.loads(again.read_text()) == s
    print(f"proxy kill -9: {len(lost)} of {len(outs)} agent messages lost, counted {m['not_delivered']}")
