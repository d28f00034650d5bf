"""Centralised reference: one joint QP over all agents, same cost, constraints and SQP loop."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from agent.local_qp import LocalQP, SolverConfig, StageCost, collision_normals
from agent.models import DynamicsModel

__all__ = ["CentralResult", "solve_central"]


@dataclass
class CentralResult:
    x: np.ndarray
    u: np.ndarray
    ok: bool
    sqp_iterations: int
    wall_ms: float
    step_norms: list[float]


def solve_central(
    model: DynamicsModel,
    K: int,
    costs: list[StageCost],
    x0: np.ndarray,
    x_init: np.ndarray,
    u_init: np.ndarray,
    rhs: float,
    pairs: list[tuple[int, int]] | None = None,
    max_sqp: int = 150,
    tol: float = 1e-4,
    solver: SolverConfig = SolverConfig(),
) -> CentralResult:
    """Sequential QP on the joint problem until the largest change of a knot is below `tol`."""
    t0 = time.perf_counter()
    N = len(costs)
    if pairs is None:
        pairs = [(a, b) for a in range(N) for b in range(a + 1, N)]
    qp = LocalQP(model, K, N, {i: c for i, c in enumerate(costs)}, pairs, solver=solver)
    qp.set_penalties(np.zeros(N), np.zeros(N))
    qp.set_linear_terms(np.zeros_like(x_init), np.zeros_like(u_init), np.zeros_like(x_init), np.zeros_like(u_init))
    for i in range(N):
        qp.set_initial_state(i, x0[i])
    pos = np.array(model.pos_idx)
    a = np.array([p[0] for p in pairs], dtype=int)
    b = np.array([p[1] for p in pairs], dtype=int)
    X, U = np.array(x_init, float), np.array(u_init, float)
    d0 = x0[a][:, pos] - x0[b][:, pos]
    fb = d0 / np.maximum(np.linalg.norm(d0, axis=-1, keepdims=True), 1e-12)
    steps: list[float] = []
    ok = True
    it = 0
    for it in range(1, max_sqp + 1):
        for i in range(N):
            A, B, c = model.linearize(X[i], U[i])
            qp.set_dynamics(A, B, c, copy=i)
        if len(pairs):
            pa, pb = X[a][:, 1:][..., pos], X[b][:, 1:][..., pos]
            qp.set_pair_rows(collision_normals(pa, pb, np.broadcast_to(fb[:, None, :], pa.shape)), rhs)
        res = qp.solve()
        if not res.ok:
            ok = False
            break
        step = float(np.max(np.abs(res.x - X)))
        steps.append(step)
        X, U = res.x, res.u
        if step < tol:
            break
    return CentralResult(X, U, ok, it, 1e3 * (time.perf_counter() - t0), steps)
