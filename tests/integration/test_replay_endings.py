"""`swarm replay --summary` equals the live summary.json for the ways an MPC run ends by itself:
done (every robot home), collision (the sim's judge, safety filter off), and the filter's own
row set (on, same run: no collision). The time-limit ending is covered by test_replay_mpc.py.
Small kinematic runs of FC-Opt (one iteration per step), started together."""

from __future__ import annotations

import pytest

from tests.integration.util import recomputed_summary, up_side_by_side

COMMON = ["--method", "fc", "--period-ms", "60", "--backend", "kinematic", "--seed", "0", "-q", "--solve-by", "off"]
RUNS = {
    "done": ["--agents", "2"],  # two cars swap across the circle: about 6 s of sim time
    "collision": ["--agents", "8", "--safety", "off"],  # FC-Opt's 8-car swap collides at 2.5 s
    "saved": ["--agents", "8", "--time-limit", "4"],  # the same with the filter (default on)
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    outs = up_side_by_side(tmp_path_factory.mktemp("endings"), {f"end-{name}": [*args, *COMMON] for name, args in RUNS.items()}, 240)
    return {name: outs[f"end-{name}"] for name in RUNS}


@pytest.mark.parametrize("name, end", [("done", "done"), ("collision", "collision"), ("saved", "time limit")])
def test_replay_summary_equals_live_for_each_ending(runs, name, end, capsys):
    live, again = recomputed_summary(runs[name], capsys)
    assert live["end"] == again["end"] == end
    if end == "done":
        assert live["success"] and live["reached"] == 2
    if end == "collision":
        assert live["collisions"] > 0 and not live["success"] and live["safety"]["filtered"] == 0
    if name == "saved":
        assert live["collisions"] == 0 and live["safety"]["interventions"] > 0 == live["safety"]["deadlocks"]
