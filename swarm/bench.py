"""`swarm bench`: timings of the numerical core on this machine, as one JSON object.

* local_solve_ms: one LocalQP.solve() call (update + OSQP solve, wall time) of agent 0,
  neighbourhood of 4, K=40, double integrator, inside a running ADMM loop (N=8 circle
  swap, P_delay=0.4, d_max=2, 5 SQP steps per iteration).
* cvxpy_local_solve_ms: the very same sequence of local problems (same z, y, rho,
  normals, replayed) through CVXPY with parameters and OSQP at the same settings,
  warm-started: the paper prototype's path.
* iteration_ms_per_agent: one whole ADMM iteration of the in-process engine divided by
  N, neighbourhood of 4 nearest, for N = 8..64.
* central_ms / distributed_ms: whole solve of the circle swap by the central joint QP
  and by the in-process distributed engine (30 iterations); at N=16 the distributed
  agents use their 8 nearest neighbours (all 16 would be a 16-copy QP per agent).
"""

from __future__ import annotations

import platform
import time
from dataclasses import replace

import numpy as np

from agent.central import solve_central
from agent.local_qp import OsqpSettings
from bridge.delay import DelayConfig, DelayModel
from sim.scenarios.trajopt import circle_swap
from swarm.engine import Engine
from swarm.plan import build_agents
from swarm.shared_params import SHARED

__all__ = ["run_bench"]


def _stats(v) -> dict:
    v = np.asarray(v, dtype=float)
    return {"median": round(float(np.median(v)), 3), "p95": round(float(np.percentile(v, 95)), 3), "n": int(v.size)}


class _Recorder:
    """Wraps one agent's LocalQP to log every problem it is asked to solve."""

    def __init__(self, qp) -> None:
        self.qp = qp
        self.log: list[dict] = []
        self.times: list[float] = []
        self.solutions: list[np.ndarray] = []
        self._solve = qp.solve
        qp.solve = self.solve

    def solve(self, warm=None):
        qp = self.qp
        self.log.append(
            {
                "rho": qp._rho.copy(),
                "mu": qp._mu.copy(),
                "q": qp._q.copy(),
                "normals": qp._vals[qp._col_slice].reshape(len(qp.pairs), qp.K, 2, qp.pdim)[:, :, 0, :].copy(),
                "rhs": qp.l[qp._row_col],
            }
        )
        res = self._solve(warm)
        self.times.append(res.solve_ms)
        self.solutions.append(res.x)
        return res


def _cvxpy_replay(agent, log: list[dict], solutions: list | None = None) -> list[float]:
    import cvxpy as cp

    qp = agent.qp
    m, K, nx, nu = qp.m, qp.K, qp.nx, qp.nu
    model, cost, st = agent.model, agent.cost, agent.cfg.osqp
    X = [cp.Variable((K + 1, nx)) for _ in range(m)]
    U = [cp.Variable((K, nu)) for _ in range(m)]
    rho = [cp.Parameter(nonneg=True) for _ in range(m)]
    mu = [cp.Parameter(nonneg=True) for _ in range(m)]
    qx = [cp.Parameter((K + 1, nx)) for _ in range(m)]
    qu = [cp.Parameter((K, nu)) for _ in range(m)]
    nrm = [cp.Parameter((K, qp.pdim)) for _ in qp.pairs]
    rhs = cp.Parameter()
    e = X[0] - np.tile(cost.goal, (K + 1, 1))
    obj = 0.5 * cp.sum(cp.multiply(np.tile(cost.q, (K, 1)), cp.square(e[:K]))) + 0.5 * cp.sum(cp.multiply(cost.qf, cp.square(e[K])))
    obj += 0.5 * cp.sum(cp.multiply(np.tile(cost.r, (K, 1)), cp.square(U[0])))
    cons = []
    for c in range(m):
        # consensus terms rho/2|x|^2 + (y - rho z).x, i.e. rho/2|x - z + y/rho|^2 up to a constant
        obj += rho[c] / 2 * cp.sum_squares(X[c]) + cp.sum(cp.multiply(qx[c], X[c]))
        obj += mu[c] / 2 * cp.sum_squares(U[c]) + cp.sum(cp.multiply(qu[c], U[c]))
        cons += [X[c][0] == agent.x0[c], X[c][1:] == X[c][:-1] @ model.A.T + U[c] @ model.B.T]
        cons += [U[c] <= np.tile(model.u_max, (K, 1)), U[c] >= np.tile(model.u_min, (K, 1))]
    pos = list(model.pos_idx)
    for p, (a, b) in enumerate(qp.pairs):
        cons.append(cp.sum(cp.multiply(nrm[p], X[a][1:, pos] - X[b][1:, pos]), axis=1) >= rhs)
    prob = cp.Problem(cp.Minimize(obj), cons)
    nxk = (K + 1) * nx
    times = []
    # the same OSQP settings as ours (CVXPY passes warm_start itself)
    kw = {k: v for k, v in st.as_kwargs().items() if k not in ("warm_starting", "verbose")}
    for n, rec in enumerate(log):
        qc = (rec["q"] - qp._q_cost).reshape(m, qp.nblk)
        for c in range(m):
            rho[c].value, mu[c].value = float(rec["rho"][c]), float(rec["mu"][c])
            qx[c].value = qc[c, :nxk].reshape(K + 1, nx)
            qu[c].value = qc[c, nxk:].reshape(K, nu)
        for p in range(len(qp.pairs)):
            nrm[p].value = rec["normals"][p]
        rhs.value = float(rec["rhs"])
        t0 = time.perf_counter()
        prob.solve(solver=cp.OSQP, warm_start=True, **kw)
        if n > 0:  # the first call compiles the problem
            times.append(1e3 * (time.perf_counter() - t0))
        if solutions is not None:
            solutions.append(np.stack([v.value for v in X]))
    return times


def _engine(n: int, k: int | None, delay: DelayConfig, osqp: OsqpSettings | None = None):
    sc = replace(SHARED.scenario, n_agents=n, neighbourhood=k)
    prob = circle_swap(sc, seed=0)
    agents = build_agents(prob, replace(SHARED.admm, d_max=delay.d_max, osqp=osqp or SHARED.admm.osqp))
    return prob, agents, Engine(agents, DelayModel(delay, record=False))


def run_bench(quick: bool = False) -> dict:
    delay = DelayConfig(0.4, 2, 0.0, 0)
    out: dict = {"machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()}}

    # one local solve inside a running loop, and the same problems through CVXPY
    prob, agents, eng = _engine(8, 4, delay)
    rec = _Recorder(agents[0].qp)
    eng.run(6 if quick else 30)
    out["local_solve_ms"] = _stats(rec.times[5:])  # after the first iteration's cold solves
    out["local_qp_size"] = {"variables": agents[0].qp.n, "rows": agents[0].qp.n_rows}
    try:
        cvx = _cvxpy_replay(agents[0], rec.log[: 15 if quick else 60])
        out["cvxpy_local_solve_ms"] = _stats(cvx[4:])
        out["cvxpy_ratio"] = round(out["cvxpy_local_solve_ms"]["median"] / out["local_solve_ms"]["median"], 1)
    except ImportError:
        out["cvxpy_local_solve_ms"] = None
        out["cvxpy_ratio"] = None

    # per-agent cost of one iteration, fixed neighbourhood of 4
    per = {}
    for n in (8, 16, 32, 64):
        _, _, e = _engine(n, 4, delay)
        iters = 3 if quick else 6
        walls = [e.step(t).wall_ms for t in range(iters)]
        per[str(n)] = round(float(np.mean(walls[1:])) / n, 3)
    out["iteration_ms_per_agent"] = per

    central, dist = {}, {}
    for n in (8, 16):
        sc = replace(SHARED.scenario, n_agents=n)
        p = circle_swap(sc, seed=0)
        res = solve_central(p.model, p.K, p.costs, p.x0, p.x_init, p.u_init, SHARED.admm.rhs, settings=SHARED.admm.osqp)
        central[str(n)] = round(res.wall_ms, 1)
        if quick and n == 16:
            continue
        _, _, e = _engine(n, None if n == 8 else 8, delay)
        t0 = time.perf_counter()
        e.run(30)
        dist[str(n)] = round(1e3 * (time.perf_counter() - t0), 1)
    out["central_ms"] = central
    out["distributed_ms"] = dist
    out["conditions"] = "N=8 circle swap, shared configuration, P_delay=0.4, d_max=2, 5 SQP steps; distributed_ms at N=16 uses 8 nearest neighbours"
    return out
