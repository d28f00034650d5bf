"""Soft collision rows (exact L1): equal to the hard rows when those are feasible, never infeasible."""

from __future__ import annotations

import numpy as np
import pytest

from agent.local_qp import LocalQP, OsqpSettings, SolverConfig, StageCost, collision_normals
from agent.models import DoubleIntegrator2D
from swarm.core.errors import ConfigError

TIGHT = OsqpSettings(eps_abs=1e-8, eps_rel=1e-8, polish=True)
K = 10


def _qp(x0: np.ndarray, rhs: float, soft: float | None) -> tuple[LocalQP, np.ndarray]:
    model = DoubleIntegrator2D(0.1, a_max=1.0)
    goals = np.array([[1.0, 0.0, 0, 0], [-1.0, 0.0, 0, 0]])
    costs = {c: StageCost(goals[c], np.array([1.0, 1.0, 0.1, 0.1]), np.array([0.1, 0.1]), np.array([5.0] * 4)) for c in range(2)}
    qp = LocalQP(model, K, 2, costs, [(0, 1)], solver=SolverConfig("osqp", TIGHT), soft_collisions=soft)
    A, B, c = model.linearize(np.zeros((K + 1, 4)), np.zeros((K, 2)))
    qp.set_dynamics(A, B, c)
    qp.set_penalties(np.full(2, 1e-3), np.full(2, 1e-3))
    qp.set_linear_terms(np.zeros((2, K + 1, 4)), np.zeros((2, K, 2)), np.zeros((2, K + 1, 4)), np.zeros((2, K, 2)))
    for i in range(2):
        qp.set_initial_state(i, x0[i])
    n = collision_normals(np.tile(x0[0, :2], (1, K, 1)), np.tile(x0[1, :2], (1, K, 1)), np.array([0.0, 1.0]))
    qp.set_pair_rows(n, rhs)
    return qp, n


def test_soft_rows_equal_hard_rows_when_feasible():
    # two robots 1 m apart in y swap along x; the rows keep them >= 0.8 apart along the normal
    x0 = np.array([[-1.0, 0.5, 0, 0], [1.0, -0.5, 0, 0]])
    hard, _ = _qp(x0, 0.8, None)
    soft, _ = _qp(x0, 0.8, 100.0)
    rh, rs = hard.solve(), soft.solve()
    assert rh.ok and rs.ok
    assert rs.slack < 1e-6
    assert np.abs(rh.x - rs.x).max() < 1e-4
    assert np.abs(rh.u - rs.u).max() < 1e-4
    assert soft.n == hard.n + K  # one slack per collision row


def test_soft_rows_solve_what_hard_rows_cannot():
    # rows ask for 3 m of separation at knot 1, unreachable from 1 m apart with |a| <= 1
    x0 = np.array([[0.0, 0.5, 0, 0], [0.0, -0.5, 0, 0]])
    hard, n = _qp(x0, 3.0, None)
    assert not hard.solve().ok
    soft, n = _qp(x0, 3.0, 100.0)
    r = soft.solve()
    assert r.ok
    # the violation it accepted is the shortfall of the rows, computed from the solution
    sep = np.einsum("kd,kd->k", n[0], r.x[0, 1:, :2] - r.x[1, 1:, :2])
    assert r.slack == pytest.approx(float((3.0 - sep).max()), abs=1e-5)
    assert r.slack > 1.0


def test_soft_weight_is_validated():
    with pytest.raises(ConfigError, match="soft_collisions"):
        _qp(np.zeros((2, 4)), 0.5, -1.0)
