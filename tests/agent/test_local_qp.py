"""The OSQP local QP against an independent formulation (CVXPY + Clarabel) and a KKT solve."""

from __future__ import annotations

import numpy as np
import pytest

from agent.local_qp import LocalQP, OsqpSettings, SolverConfig, StageCost, collision_normals
from agent.models import DoubleIntegrator2D

cp = pytest.importorskip("cvxpy")

TIGHT = OsqpSettings(eps_abs=1e-9, eps_rel=1e-9, polish=True)
K = 12
QP_ATOL = 1e-4  # two different solvers (OSQP, Clarabel) at tight tolerances


def _setup(m: int, pairs, a_max=2.0):
    model = DoubleIntegrator2D(0.1, a_max=a_max)
    goal = np.array([1.0, 0.5, 0.0, 0.0])
    cost = StageCost(goal, np.array([1.0, 1.0, 0.1, 0.1]), np.array([0.2, 0.2]), np.array([5.0, 5.0, 5.0, 5.0]))
    qp = LocalQP(model, K, m, {0: cost}, pairs, solver=SolverConfig("osqp", TIGHT))
    A, B, c = model.linearize(np.zeros((K + 1, 4)), np.zeros((K, 2)))
    qp.set_dynamics(A, B, c)
    return model, cost, qp


def _cvxpy_solve(model, cost, m, x0, z, w, y, lam, rho, mu, pairs=(), normals=None, rhs=0.0):
    X = [cp.Variable((K + 1, 4)) for _ in range(m)]
    U = [cp.Variable((K, 2)) for _ in range(m)]
    obj = 0
    e = X[0] - np.tile(cost.goal, (K + 1, 1))
    obj += 0.5 * cp.sum(cp.multiply(np.tile(cost.q, (K, 1)), cp.square(e[:K]))) + 0.5 * cp.sum(cp.multiply(cost.qf, cp.square(e[K])))
    obj += 0.5 * cp.sum(cp.multiply(np.tile(cost.r, (K, 1)), cp.square(U[0])))
    cons = []
    for c in range(m):
        obj += rho[c] / 2 * cp.sum_squares(X[c] - z[c] + y[c] / rho[c]) + mu[c] / 2 * cp.sum_squares(U[c] - w[c] + lam[c] / mu[c])
        cons += [X[c][0] == x0[c], cp.abs(U[c]) <= model.u_max[0]]
        for k in range(K):
            cons.append(X[c][k + 1] == model.A @ X[c][k] + model.B @ U[c][k])
    for p, (a, b) in enumerate(pairs):
        for k in range(1, K + 1):
            cons.append(normals[p, k - 1] @ (X[a][k, :2] - X[b][k, :2]) >= rhs)
    cp.Problem(cp.Minimize(obj), cons).solve(solver=cp.CLARABEL)
    return np.stack([v.value for v in X]), np.stack([v.value for v in U])


def test_matches_cvxpy_with_consensus_and_collision_rows():
    m, pairs = 3, [(0, 1), (0, 2), (1, 2)]
    model, cost, qp = _setup(m, pairs)
    rng = np.random.default_rng(0)
    x0 = np.array([[0.0, 0.0, 0, 0], [0.6, 0.1, 0, 0], [0.2, 0.8, 0, 0]])
    z = x0[:, None, :] + np.linspace(0, 1, K + 1)[None, :, None] * np.array([1.0, 0.5, 0, 0]) + rng.normal(scale=0.05, size=(m, K + 1, 4))
    w = rng.normal(scale=0.1, size=(m, K, 2))
    y = rng.normal(scale=0.01, size=(m, K + 1, 4))
    lam = rng.normal(scale=0.001, size=(m, K, 2))
    rho = np.array([0.1, 0.05, 0.2])
    mu = np.array([0.001, 0.002, 0.001])
    normals = collision_normals(z[[0, 0, 1]][:, 1:, :2], z[[1, 2, 2]][:, 1:, :2], np.array([1.0, 0.0]))
    for c in range(m):
        qp.set_initial_state(c, x0[c])
    qp.set_penalties(rho, mu)
    qp.set_linear_terms(z, w, y, lam)
    qp.set_pair_rows(normals, 0.4)
    res = qp.solve()
    assert res.ok, res.status
    xr, ur = _cvxpy_solve(model, cost, m, x0, z, w, y, lam, rho, mu, pairs, normals, 0.4)
    np.testing.assert_allclose(res.x, xr, atol=QP_ATOL)
    np.testing.assert_allclose(res.u, ur, atol=QP_ATOL)
    # a collision row is active, so the test exercises them
    gaps = [np.einsum("kd,kd->k", normals[p], res.x[a][1:, :2] - res.x[b][1:, :2]) for p, (a, b) in enumerate(pairs)]
    assert min(g.min() for g in gaps) == pytest.approx(0.4, abs=1e-5)


def test_input_box_is_respected():
    model, cost, qp = _setup(1, [], a_max=0.3)
    qp.set_initial_state(0, np.zeros(4))
    qp.set_penalties(np.array([0.1]), np.array([0.001]))
    qp.set_linear_terms(np.zeros((1, K + 1, 4)), np.zeros((1, K, 2)), np.zeros((1, K + 1, 4)), np.zeros((1, K, 2)))
    res = qp.solve()
    assert res.ok
    assert np.abs(res.u).max() <= 0.3 + 1e-6
    assert np.abs(res.u).max() >= 0.3 - 1e-6  # the goal is far: the limit binds


def test_no_refactorisation_when_nothing_changed(monkeypatch):
    model, cost, qp = _setup(2, [(0, 1)])
    for c in range(2):
        qp.set_initial_state(c, np.array([c * 1.0, 0, 0, 0]))
    z = np.zeros((2, K + 1, 4))
    z[1, :, 0] = 1.0
    qp.set_penalties(np.array([0.1, 0.1]), np.array([0.001, 0.001]))
    qp.set_linear_terms(z, np.zeros((2, K, 2)), np.zeros_like(z), np.zeros((2, K, 2)))
    n = collision_normals(z[[0], 1:, :2], z[[1], 1:, :2], np.array([1.0, 0.0]))
    qp.set_pair_rows(n, 0.5)
    qp.solve()
    calls = []
    orig = qp.backend._solver.update
    monkeypatch.setattr(qp.backend._solver, "update", lambda **kw: (calls.append(sorted(kw)), orig(**kw))[1])
    qp.set_penalties(np.array([0.1, 0.1]), np.array([0.001, 0.001]))  # same values
    qp.set_pair_rows(n, 0.5)  # same normals
    qp.solve()
    assert calls[-1] == ["l", "q", "u"]
    qp.set_penalties(np.array([0.05, 0.1]), np.array([0.001, 0.001]))
    qp.solve()
    assert "Px" in calls[-1] and "Ax" not in calls[-1]
    qp.set_pair_rows(-n, 0.5)
    qp.solve()
    assert "Ax" in calls[-1] and "Px" not in calls[-1]


def test_a_deadline_stops_the_solve_with_its_iterate_and_clearing_it_converges_again():
    """A passed deadline: OSQP stops after MIN_SOLVE_S with its current iterate, which is used
    (ok, capped, counted); without a deadline the same problem solves to the CVXPY answer."""
    import time

    m, pairs = 3, [(0, 1), (0, 2), (1, 2)]
    x0 = np.array([[0.0, 0.0, 0, 0], [0.6, 0.1, 0, 0], [0.2, 0.8, 0, 0]])
    z = x0[:, None, :] + np.linspace(0, 1, K + 1)[None, :, None] * np.array([1.0, 0.5, 0, 0])
    w, y, lam = np.zeros((m, K, 2)), np.zeros((m, K + 1, 4)), np.zeros((m, K, 2))
    rho, mu = np.full(m, 0.1), np.full(m, 0.001)
    normals = collision_normals(z[[0, 0, 1]][:, 1:, :2], z[[1, 2, 2]][:, 1:, :2], np.array([1.0, 0.0]))

    def built():
        model, cost, qp = _setup(m, pairs)
        for c in range(m):
            qp.set_initial_state(c, x0[c])
        qp.set_penalties(rho, mu)
        qp.set_linear_terms(z, w, y, lam)
        qp.set_pair_rows(normals, 0.4)
        return model, cost, qp

    model, cost, free = built()
    full = free.solve()
    assert full.ok and not full.capped and free.capped == 0
    _, _, qp = built()
    qp.deadline = time.perf_counter() - 1.0
    capped = qp.solve()
    assert capped.ok and capped.capped and capped.status == "run time limit reached", capped.status
    assert capped.iterations < full.iterations and qp.capped == 1
    assert np.all(np.isfinite(capped.x))
    qp.deadline = None
    res = qp.solve()
    assert res.ok and not res.capped and res.status == "solved", res.status
    assert qp.capped == 1
    xr, ur = _cvxpy_solve(model, cost, m, x0, z, w, y, lam, rho, mu, pairs, normals, 0.4)
    np.testing.assert_allclose(res.x, xr, atol=QP_ATOL)
    assert np.max(np.abs(capped.x - xr)) > 10 * QP_ATOL  # the capped iterate was not the answer
