"""`swarm up --record all|viz|none` and `--foxglove` end to end: three small runs side by side. The
viz recording is smaller, holds the /viz channels and the verdict's raw channels but none of the
traffic, and still gives `swarm replay --summary` equal to summary.json; `none` starts no recorder
and writes summary.json from live data; the live view serves the run's scene to a WebSocket client
while it runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from swarm.core.keys import parse_key
from swarm.recorder.reader import summary_counts
from tests.integration.util import finish, foxglove_scenes, free_port, recomputed_summary, start_up

MPC = ["--scenario", "circle", "--agents", "3", "--time-limit", "0.45", "--admm-iters", "2", "--period-ms", "60", "--delay-prob", "0.3", "--seed", "1", "--backend", "kinematic", "-q"]
TRAJOPT = ["--agents", "3", "--iterations", "4", "--horizon", "12", "--period-ms", "300", "-q"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("record")
    port = free_port()
    procs = {
        "all": start_up(root, "rall", *MPC),
        "viz": start_up(root, "rviz", *MPC, "--record", "viz", "--foxglove", "--foxglove-port", str(port)),
        "none": start_up(root, "rnone", *TRAJOPT, "--record", "none"),
    }
    try:
        # while the viz run goes on: a Foxglove client on its live view
        live = foxglove_scenes(port, 90, to_close=True)  # the whole run, until its recorder closes the view
        rcs = {k: finish(p, 120) for k, (p, _, _) in procs.items()}
    finally:
        for p, _, _ in procs.values():
            p.kill_tree()
    for k, (p, _, _) in procs.items():
        assert rcs[k] in (0, 1), p.text  # 1: the short run did not reach its goals; it completed
    return {"dirs": {k: Path(out) for k, (_, _, out) in procs.items()}, "procs": {k: p for k, (p, _, _) in procs.items()}, "live": live}


def _sections(mcap: Path) -> set[str]:
    return {"viz" if t.startswith("/viz/") else (parse_key(t).section + ("/state" if parse_key(t).rest == ("state",) else "")) for t in summary_counts(mcap)}


def test_viz_recording_is_smaller_and_keeps_no_traffic(runs):
    d = runs["dirs"]
    full, lean = d["all"] / "run.mcap", d["viz"] / "run.mcap"
    assert lean.stat().st_size < full.stat().st_size / 2, (lean.stat().st_size, full.stat().st_size)
    assert {"out", "in", "cmd", "sim/state"} <= _sections(full)
    assert _sections(lean) == {"viz", "control", "metrics", "roster"}
    counts = summary_counts(lean)
    assert counts["/viz/scene"] > 0 and any(t.startswith("/viz/agent/") for t in counts)


def test_viz_recording_gives_the_same_summary(runs, capsys):
    d = runs["dirs"]["viz"]
    live, _ = recomputed_summary(d, capsys)
    m = live["messages"]
    assert m["record"] == "viz"
    # what the recorder saw and left out is counted: the traffic counts mean what they mean with all
    assert m["recorded"] == m["sent"] > 0 and m["states_recorded"] == live["steps"] + 1 and m["commands_recorded"] > 0
    assert m["seq"]["missing"] == 0


def test_record_none_writes_a_summary_and_no_recording(runs):
    d = runs["dirs"]["none"]
    assert not (d / "run.mcap").exists() and not (d / "logs" / "recorder.log").exists()
    s = json.loads((d / "summary.json").read_text())
    assert s["messages"]["record"] == "none" and s["messages"]["recorded"] is None and s["messages"]["seq"] is None
    assert s["messages"]["sent"] == 3 * 4 * 2 * 2 and len(s["goal_errors"]) == 3 and "recorder" not in s["pids"]
    assert not any("run.mcap" in ln for ln in runs["procs"]["none"].lines)


def test_live_view_serves_the_running_scene(runs):
    chans, got = runs["live"]
    assert {"/viz/scene", "/viz/residuals"} <= set(chans)
    assert chans["/viz/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert got and all(len(u.entities) >= 1 for _, _, u in got)
    steps = json.loads((runs["dirs"]["viz"] / "summary.json").read_text())["steps"]
    print(f"live view: {len(got)} scene updates received over a run of {steps} control steps")
    assert len(got) >= steps  # at least one scene update per control step
    ids = {e.id for _, _, u in got for e in u.entities}
    assert any(i.startswith("robot/") for i in ids)
    log = (runs["dirs"]["viz"] / "logs" / "recorder.log").read_text()
    assert "live view on ws://localhost:" in log
    assert any(ln.startswith("live view: ws://localhost:") for ln in runs["procs"]["viz"].lines)  # said with -q too


def test_mpc_figures_need_the_full_recording(runs, capsys, tmp_path):
    from swarm.cli import main as cli_main

    lean = runs["dirs"]["viz"] / "run.mcap"
    assert cli_main(["replay", str(lean), "--plot", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--record viz" in err and not (tmp_path / "p").exists()
    assert cli_main(["inspect", str(lean)]) == 0
    out = capsys.readouterr().out
    assert "record viz:" in out and "(counted, not kept: --record viz)" in out and "success   False  (end: time limit" in out
