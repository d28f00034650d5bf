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
