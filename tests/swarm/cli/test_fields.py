"""The result lines' MPC fields (swarm/cli/fields.py, swarm/deploy/outputs.mpc_verdict): what the
scenario's task judges, which in the warehouse is deliveries and deadlocks, not a goal error (its
goals move on when reached: the distance to the last one means nothing)."""

from __future__ import annotations

import numpy as np

from sim.scenarios.mpc import make_scenario
from swarm.cli.fields import mpc_outcome
from swarm.deploy.outputs import mpc_verdict


def _summary(scenario: str, n: int, **task) -> dict:
    """A judge's keys (sim/episode.py) with the scenario's own task metrics."""
    logic = make_scenario(scenario, n).task_logic()
    for k, v in task.items():
        setattr(logic, k, v)
    return {"makespan_s": None, "steps": 800, "end": "time limit", "collisions": 0, "min_separation": 0.61, "fallbacks": 3,
            "goal_errors": [8.583] + [0.1] * (n - 1), **logic.metrics()}


def test_the_warehouse_line_gives_deliveries_against_the_target_and_no_goal_error():
    s = _summary("warehouse", 4, deliveries=np.array([2, 3, 1, 2]), deadlocks=1)
    line = mpc_outcome(s)
    assert "deliveries=8 (3/4 robots made 2)  deadlocks=1  collisions=0" in line, line
    assert "goal_err" not in line and "reached" not in line, line
    assert mpc_verdict(s) == "end=time limit collisions=0 min_sep=0.610 deliveries=8 (3/4 robots made 2) deadlocks=1 fallbacks=3"


def test_a_goal_reaching_line_gives_robots_home_and_the_largest_goal_error():
    s = _summary("circle", 3, reached=np.array([True, False, True]))
    line = mpc_outcome(s)
    assert "reached=2/3  max_goal_err=8.583  collisions=0  min_sep=0.610  fallbacks=3" in line, line
    assert "deliveries" not in line
    assert mpc_verdict(s) == "end=time limit collisions=0 min_sep=0.610 reached=2/3 max_goal_err=8.583 fallbacks=3"
