"""Separation on segments against dense sampling; makespan and success rules."""

from __future__ import annotations

import numpy as np

from swarm.run.inproc import makespan
from swarm.run.metrics import evaluate_trajectories, pairwise_min_distance


def test_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(4, 6, 2))
    d = pairwise_min_distance(p)
    s = np.linspace(0, 1, 2001)
    dense = p[:, :-1, None, :] + s[None, None, :, None] * (p[:, 1:, None, :] - p[:, :-1, None, :])
    dense = dense.reshape(4, -1, 2)
    for a in range(4):
        for b in range(a + 1, 4):
            ref = np.linalg.norm(dense[a] - dense[b], axis=-1).min()
            assert d[a, b] <= ref + 1e-12
            assert d[a, b] >= ref - 1e-5


def test_crossing_between_knots_is_a_collision():
    # two agents swap through each other between knots 0 and 1: knots 2 m apart, segment 0
    x = np.zeros((2, 2, 4))
    x[0, :, 0] = [-1.0, 1.0]
    x[1, :, 0] = [1.0, -1.0]
    u = np.zeros((2, 1, 2))
    goals = x[:, -1].copy()
    ev = evaluate_trajectories(x, u, goals, (0, 1), 0.5, [])
    assert ev["collisions"] == 1 and not ev["success"] and ev["min_separation"] < 1e-12


def test_makespan():
    x = np.zeros((1, 5, 4))
    x[0, :, 0] = [3.0, 2.0, 0.05, 0.0, 0.0]
    assert makespan(x, np.zeros((1, 4)), (0, 1), 0.5, 0.1) == 1.0
    x[0, -1, 0] = 1.0
    assert makespan(x, np.zeros((1, 4)), (0, 1), 0.5, 0.1) is None


def test_staleness_beyond_the_proxys_largest_delay_is_counted():
    from swarm.run.metrics import staleness_stats

    s = staleness_stats([0, 1, 2, 3, 0, 4, 2, 0], d_max=2)
    assert s["beyond_d_max"] == 2 and s["beyond_d_max_share"] == 2 / 8 and s["max"] == 4
    assert "beyond_d_max" not in staleness_stats([0, 1])  # no d_max given: nothing to compare with
    assert staleness_stats([], d_max=2)["beyond_d_max"] == 0


def test_the_behind_note_names_late_iterations_and_runtime_staleness():
    from swarm.cli.up import _behind

    s = {"timings": {"late_iterations": 9, "period_ms": 135.0}, "staleness": {"beyond_d_max": 55, "beyond_d_max_share": 55 / 35520},
         "config": {"mpc": {"delay": {"max_delay": 2}}}}
    (line,) = _behind(s)
    assert line.startswith("behind: 9 agent-iterations missed the 135 ms period; 55 consumed messages (0.15 %)") and "largest delay (2)" in line
    assert _behind({"timings": {"late_iterations": 0}, "staleness": {"beyond_d_max": 0}}) == []
    # messages after their phase alone are no lateness (a stopped run has many): no note; with
    # late iterations they are named, beyond those the proxy delayed
    late = {"timings": {"late_iterations": 0, "late_messages": 12, "period_ms": 200.0}, "messages": {"delayed_by_proxy": 5}, "staleness": {"beyond_d_max": 0}}
    assert _behind(late) == []
    (line,) = _behind({**late, "timings": {**late["timings"], "late_iterations": 3}})
    assert line.startswith("behind: 3 agent-iterations missed the 200 ms period; 7 messages the proxy did not delay arrived after the phase")
    (line,) = _behind({**late, "staleness": {"beyond_d_max": 4, "beyond_d_max_share": 0.01}})
    assert line.startswith("behind: 7 messages the proxy did not delay") and "0 agent-iterations" not in line
    # FC-Opt's staleness beyond d_max is its own (asymmetric neighbourhoods), not the runtime's
    fc = {"method": "fc", "timings": {"late_iterations": 0, "late_messages": 0}, "staleness": {"beyond_d_max": 42, "beyond_d_max_share": 0.04}}
    assert _behind(fc) == [] and _behind({**fc, "method": "da"}) != []
