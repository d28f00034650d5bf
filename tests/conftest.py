"""Shared fixtures: small problems that run in seconds."""

from __future__ import annotations

import numpy as np
import pytest

from agent.local_qp import StageCost
from agent.models import DoubleIntegrator2D
from sim.scenarios.trajopt import TrajoptProblem

ATOL = 1e-3  # one tolerance for numerical comparisons against an independent solve


def radial_problem(n: int = 4, K: int = 20, radius: float = 5.0, step: float = 1.0, dt: float = 0.075) -> TrajoptProblem:
    """n double integrators far apart, each moving radially outward: collision rows inactive."""
    model = DoubleIntegrator2D(dt, a_max=50.0)
    ang = 2 * np.pi * np.arange(n) / n
    start = radius * np.stack([np.cos(ang), np.sin(ang)], 1)
    goal = (radius + step) * np.stack([np.cos(ang), np.sin(ang)], 1)
    x0 = np.hstack([start, np.zeros((n, 2))])
    goals = np.hstack([goal, np.zeros((n, 2))])
    costs = [StageCost(g, np.array([1.0, 1.0, 0.0, 0.0]), np.array([0.1, 0.1]), np.array([10.0, 10.0, 10.0, 10.0])) for g in goals]
    s = np.linspace(0, 1, K + 1)
    p = start[:, None] + s[None, :, None] * (goal - start)[:, None]
    x_init = np.concatenate([p, np.zeros_like(p)], axis=2)
    x_init[:, 0] = x0
    return TrajoptProblem(
        name="radial",
        model=model,
        K=K,
        r_min=0.5,
        x0=x0,
        goals=goals,
        costs=costs,
        x_init=x_init,
        u_init=np.zeros((n, K, 2)),
        neighbours=[[i] + [j for j in range(n) if j != i] for i in range(n)],
        geometry={},
    )


@pytest.fixture
def radial():
    return radial_problem()
