"""The local consensus QP of one agent, built once and then only updated; any backend solves it.

Decision vector: for each copy c (c = 0 is the problem's owner in ADMM) the block
[x_0 .. x_K, u_0 .. u_{K-1}]. The same class serves the centralised reference (every
copy carries its own cost, no consensus terms) and FC-Opt (one copy plus rows against
neighbours' fixed predictions), so all methods share cost, constraints and solver. The
solver is a backend of `agent.qp_solvers` (OSQP, PIQP or their hybrid), chosen per run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from agent.models import DynamicsModel
from agent.qp_layout import QPLayout
from agent.qp_solvers import OsqpSettings, QPBackend, QPData, SolverConfig, make_solver
from swarm.core.errors import ConfigError

__all__ = ["OsqpSettings", "SolverConfig", "StageCost", "LocalQP", "QPResult", "collision_normals", "NON_FINITE"]

NON_FINITE = "non_finite_input"  # QPResult.status of a solve refused at the boundary


@dataclass(frozen=True)
class StageCost:
    """J(x, u) = sum_k 1/2 (x_k-g)'Q(x_k-g) + 1/2 u_k'R u_k + 1/2 (x_K-g)'Qf(x_K-g), diagonal weights."""

    goal: np.ndarray
    q: np.ndarray  # diag of Q, (nx,)
    r: np.ndarray  # diag of R, (nu,)
    qf: np.ndarray  # diag of Qf, (nx,)

    def value(self, x: np.ndarray, u: np.ndarray) -> float:
        e = x - self.goal
        return float(
            0.5 * np.sum(e[:-1] ** 2 * self.q) + 0.5 * np.sum(u**2 * self.r) + 0.5 * np.sum(e[-1] ** 2 * self.qf)
        )


@dataclass
class QPResult:
    ok: bool
    status: str
    iterations: int
    solve_ms: float
    x: np.ndarray = field(repr=False)  # (m, K+1, nx)
    u: np.ndarray = field(repr=False)  # (m, K, nu)
    slack: float = 0.0  # largest collision-row violation the solution accepted (soft rows only)
    capped: bool = False  # stopped at the deadline: the solver's current iterate, not converged
    fallback: bool = False  # hybrid backend: OSQP hit its cap and PIQP solved this one


def collision_normals(pa: np.ndarray, pb: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Unit normals (pa - pb)/|pa - pb| per knot; where the points coincide, `fallback`."""
    d = pa - pb
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    good = n[..., 0] > 1e-6
    out = np.where(good[..., None], d / np.maximum(n, 1e-12), fallback)
    return out


class LocalQP:
    """min 1/2 v'Pv + q'v  s.t.  l <= A v <= u, for m copies of one model over horizon K.

    Rows, in order: initial states, dynamics, input boxes, finite state bounds (k=1..K),
    pair collision rows n.(p_a - p_b) >= r (k=1..K), fixed-other rows n.p_0 >= b (k=1..K).
    """

    def __init__(
        self,
        model: DynamicsModel,
        K: int,
        m: int,
        costs: dict[int, StageCost],
        pairs: list[tuple[int, int]],
        n_fixed: int = 0,
        solver: SolverConfig = SolverConfig(),
        relin_tol: float = 0.0,
        x_bounds: tuple[np.ndarray, np.ndarray] | None = None,
        soft_collisions: float | None = None,
    ) -> None:
        """soft_collisions: None keeps collision rows hard; a weight w makes them exact-L1
        soft rows n.(p_a - p_b) + s >= rhs, s >= 0, cost w*(s + s^2/2): identical to the hard
        rows whenever their multipliers stay below w, and never infeasible (MPC)."""
        if K < 1:
            raise ConfigError("K", K, ">= 1")
        if m < 1:
            raise ConfigError("copies", m, ">= 1")
        self.model, self.K, self.m = model, K, m
        self.costs = costs
        self.pairs = list(pairs)
        self.n_fixed = n_fixed
        self.solver = solver
        self.relin_tol = relin_tol
        if soft_collisions is not None and not soft_collisions > 0:
            raise ConfigError("soft_collisions", soft_collisions, "a weight > 0, or None for hard rows")
        self.soft = soft_collisions
        lay = self.layout = QPLayout(model, K, m, self.pairs, n_fixed, x_bounds, soft_collisions is not None)
        self.nx, self.nu, self.nblk, self.pdim = lay.nx, lay.nu, lay.nblk, lay.pdim
        self.n_main, self.n_slack, self.n, self.n_rows = lay.n_main, lay.n_slack, lay.n, lay.n_rows
        self.structure = lay.structure

        # P: diagonal; cost part fixed, penalty part updated
        self._p_cost = np.zeros(self.n)
        self._q_cost = np.zeros(self.n)
        for c, cost in costs.items():
            self._write_cost(c, cost)
        if self.n_slack:
            self._p_cost[self.n_main :] = soft_collisions
            self._q_cost[self.n_main :] = soft_collisions
        self._rho = np.zeros(m)
        self._mu = np.zeros(m)
        self._pen_diag = np.zeros(self.n)
        # A's entries in pattern order, and the bounds
        self._vals = lay.constant_values()
        self.l, self.u = lay.initial_bounds(model.u_min, model.u_max)

        self.refused = 0  # solves refused because their data was not finite
        # A wall-clock deadline (time.perf_counter() seconds) for the next solves, or None. A
        # real-time runtime sets it so that a slow solve ends in time for its period: the
        # backend stops at the deadline and its current iterate is used (an inexact local
        # step, counted in `capped`). The in-process engine never sets it.
        self.deadline: float | None = None
        self.capped = 0
        self.fallbacks = 0  # hybrid backend: solves that went on to PIQP
        self.backend: QPBackend = make_solver(self.structure, solver)
        self._q = self._q_cost.copy()
        self._dirty_P = True
        self._dirty_A = True
        self.last_x: np.ndarray | None = None

    def _write_cost(self, c: int, cost: StageCost) -> bool:
        xs, us = self.layout.xsl(c), self.layout.usl(c)
        K = self.K
        qdiag = np.vstack([np.tile(cost.q, (K, 1)), cost.qf[None, :]])  # (K+1, nx)
        p_new = np.concatenate([qdiag.ravel(), np.tile(cost.r, K)])
        changed = not np.array_equal(p_new, np.concatenate([self._p_cost[xs], self._p_cost[us]]))
        self._p_cost[xs] = qdiag.ravel()
        self._p_cost[us] = np.tile(cost.r, K)
        self._q_cost[xs] = (-qdiag * cost.goal[None, :]).ravel()
        return changed

    # ---- data updates ------------------------------------------------------------------
    def set_cost(self, c: int, cost: StageCost) -> None:
        """Replace copy c's cost (a new goal changes only q; new weights refactorise)."""
        self.costs[c] = cost
        if self._write_cost(c, cost):
            self._dirty_P = True

    def set_dynamics(self, A: np.ndarray, B: np.ndarray, c: np.ndarray, copy: int | None = None) -> None:
        """Set (A_k, B_k, c_k) for one copy (or all when copy is None): shapes (K,nx,nx), (K,nx,nu), (K,nx)."""
        nx, K = self.nx, self.K
        blk = self.layout.dyn_nnz
        copies = range(self.m) if copy is None else [copy]
        na = len(self.layout.ai)
        aval = -A[:, self.layout.ai, self.layout.aj]  # (K, na)
        bval = -B[:, self.layout.bi, self.layout.bj]
        for cc in copies:
            s = self.layout.dyn.start + cc * K * blk
            block = self._vals[s : s + K * blk].reshape(K, blk)
            block[:, nx : nx + na] = aval
            block[:, nx + na :] = bval
            r = self.layout.row_dyn + cc * K * nx
            self.l[r : r + K * nx] = c.ravel()
            self.u[r : r + K * nx] = c.ravel()
        self._dirty_A = True

    def set_trust_region(self, X_ref: np.ndarray) -> None:
        """Bounds |x_k[i] - x_ref_k[i]| <= delta_i (k = 1..K) for the model's trust components."""
        if not self.layout.trust:
            return
        K, ns = self.K, len(self.layout.sb)
        lo = np.tile(self.layout.x_lo[self.layout.sb], (self.m, K, 1))
        hi = np.tile(self.layout.x_hi[self.layout.sb], (self.m, K, 1))
        for col, (i, delta) in enumerate((i, self.layout.trust.get(int(i))) for i in self.layout.sb):
            if delta is None:
                continue
            ref = X_ref[:, 1:, i]
            lo[:, :, col] = np.maximum(lo[:, :, col], ref - delta)
            hi[:, :, col] = np.minimum(hi[:, :, col], ref + delta)
        s = self.layout.row_sb
        self.l[s : s + self.m * K * ns] = lo.ravel()
        self.u[s : s + self.m * K * ns] = hi.ravel()

    def set_input_box(self, copy: int, lo: np.ndarray | None = None, hi: np.ndarray | None = None) -> None:
        """Per-knot input bounds (K, nu) of one copy; None restores the model's box. lo = hi pins
        the copy's inputs, and with its fixed initial state its whole trajectory (a robot whose
        agent is gone, predicted as it will move: its fallback)."""
        K, nu = self.K, self.nu
        s = self.layout.row_inp + copy * K * nu
        self.l[s : s + K * nu] = np.tile(self.model.u_min, K) if lo is None else np.asarray(lo, float).reshape(K * nu)
        self.u[s : s + K * nu] = np.tile(self.model.u_max, K) if hi is None else np.asarray(hi, float).reshape(K * nu)

    def set_initial_state(self, copy: int, x0: np.ndarray) -> None:
        r = self.layout.row_init + copy * self.nx
        self.l[r : r + self.nx] = x0
        self.u[r : r + self.nx] = x0

    def set_pair_rows(self, normals: np.ndarray, rhs: np.ndarray | float) -> None:
        """normals (n_pairs, K, pdim) for knots 1..K; rows n.(p_a - p_b) >= rhs."""
        npairs = len(self.pairs)
        if npairs == 0:
            return
        pd = self.pdim
        vals = np.empty((npairs, self.K, 2, pd))
        vals[:, :, 0, :] = normals
        vals[:, :, 1, :] = -normals
        vals = vals.ravel()
        s = self.layout.row_col
        self.l[s : s + npairs * self.K] = np.broadcast_to(rhs, (npairs, self.K)).ravel()
        # A re-linearisation that moves no normal by more than relin_tol keeps the
        # factorisation: the constraint is the same to that precision.
        old = self._vals[self.layout.col]
        if self.backend.is_set_up and np.max(np.abs(vals - old)) <= self.relin_tol:
            return
        self._vals[self.layout.col] = vals
        self._dirty_A = True

    def set_fixed_rows(self, normals: np.ndarray, rhs: np.ndarray, active: np.ndarray) -> None:
        """normals (n_fixed, K, pdim), rhs (n_fixed, K): rows n.p_0,k >= rhs where active, else free."""
        if self.n_fixed == 0:
            return
        vals = np.where(active[..., None], normals, 0.0).ravel()
        s = self.layout.row_fix
        self.l[s : s + self.n_fixed * self.K] = np.where(active, rhs, -np.inf).ravel()
        # unchanged values (neighbours' predictions not moved, rows inactive) keep the factorisation
        if not np.array_equal(vals, self._vals[self.layout.fix]):
            self._vals[self.layout.fix] = vals
            self._dirty_A = True

    def set_penalties(self, rho: np.ndarray, mu: np.ndarray) -> None:
        """Per-copy consensus penalties; P is refactorised only when they changed."""
        rho = np.asarray(rho, dtype=float)
        mu = np.asarray(mu, dtype=float)
        if np.array_equal(rho, self._rho) and np.array_equal(mu, self._mu) and not self._dirty_P:
            return
        self._rho, self._mu = rho.copy(), mu.copy()
        nxk = (self.K + 1) * self.nx
        d = np.empty((self.m, self.nblk))
        d[:, :nxk] = rho[:, None]
        d[:, nxk:] = mu[:, None]
        self._pen_diag[: self.n_main] = d.ravel()
        self._dirty_P = True

    def set_linear_terms(self, zt: np.ndarray, wt: np.ndarray, y: np.ndarray, lam: np.ndarray) -> None:
        """q from the consensus terms rho/2|x - z + y/rho|^2 (unscaled duals): q = y - rho z."""
        nxk = (self.K + 1) * self.nx
        qc = np.empty((self.m, self.nblk))
        qc[:, :nxk] = (y - self._rho[:, None, None] * zt).reshape(self.m, -1)
        qc[:, nxk:] = (lam - self._mu[:, None, None] * wt).reshape(self.m, -1)
        self._q = self._q_cost.copy()
        self._q[: self.n_main] += qc.ravel()

    # ---- solve -------------------------------------------------------------------------
    def finite_input(self, pdiag: np.ndarray) -> bool:
        """The data handed to OSQP is usable: P, q, A finite; bounds not NaN, l < +inf, u > -inf
        (infinite bounds on the open side are how a row says "unbounded")."""
        return bool(  # A's values in pattern order: the same set OSQP gets in CSC order
            np.all(np.isfinite(pdiag)) and np.all(np.isfinite(self._q)) and np.all(np.isfinite(self._vals))
            and not np.any(np.isnan(self.l)) and not np.any(np.isnan(self.u)) and not np.any(self.l == np.inf) and not np.any(self.u == -np.inf)
        )

    def solve(self) -> QPResult:
        """Hand what changed to the backend and solve; solve_ms is the wall time of this call.

        Non-finite data never reaches the solver: the call is refused (status
        ``non_finite_input``, counted in `refused`), the solver keeps its last good data."""
        t0 = time.perf_counter()
        pdiag = self._p_cost + self._pen_diag
        if not self.finite_input(pdiag):
            self.refused += 1
            xs, us = self.unpack(np.full(self.n, np.nan))
            return QPResult(ok=False, status=NON_FINITE, iterations=0, solve_ms=1e3 * (time.perf_counter() - t0), x=xs, u=us)
        data = QPData(pdiag, self._q, self._vals, self.l, self.u, self._dirty_P, self._dirty_A)
        limit = None if self.deadline is None else self.deadline - time.perf_counter()
        sol = self.backend.solve(data, limit)
        self._dirty_P = self._dirty_A = False
        ok = sol.x is not None
        self.capped += int(sol.capped)
        self.fallbacks += int(sol.fallback and ok)
        v = sol.x if ok else np.full(self.n, np.nan)
        if ok:
            self.last_x = v.copy()
        xs, us = self.unpack(v)
        slack = float(v[self.n_main :].max()) if self.n_slack and ok else 0.0
        return QPResult(
            ok=ok,
            status=sol.status,
            iterations=sol.iterations,
            solve_ms=1e3 * (time.perf_counter() - t0),
            x=xs,
            u=us,
            slack=slack,
            capped=sol.capped,
            fallback=sol.fallback,
        )

    def unpack(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = v[: self.n_main].reshape(self.m, self.nblk)
        nxk = (self.K + 1) * self.nx
        return b[:, :nxk].reshape(self.m, self.K + 1, self.nx), b[:, nxk:].reshape(self.m, self.K, self.nu)

    def pack(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        v = np.concatenate([x.reshape(self.m, -1), u.reshape(self.m, -1)], axis=1).ravel()
        return np.concatenate([v, np.zeros(self.n_slack)]) if self.n_slack else v

    def warm_start_primal(self, x: np.ndarray, u: np.ndarray) -> None:
        if self.backend.is_set_up:
            self.backend.warm_start(self.pack(x, u))
