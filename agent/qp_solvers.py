"""Local-QP solver backends behind one contract: OSQP, PIQP, and a hybrid of the two.

`LocalQP` owns the formulation, in OSQP's form (min 1/2 v'Pv + q'v s.t. l <= Av <= u, P
diagonal, A with a fixed pattern); a backend takes one solve's data and returns a primal
solution. The structure (`QPStructure`) is given once, so a backend can precompute its own
layout: PIQP splits the rows into equalities, single-variable boxes and general rows, and
orders the variables stage by stage for its multistage KKT solver.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
import osqp
import scipy.sparse as sp

from swarm.core import registry
from swarm.core.errors import ConfigError

__all__ = [
    "solvers",
    "OsqpSettings",
    "PiqpSettings",
    "SolverConfig",
    "QPStructure",
    "QPData",
    "Solution",
    "QPBackend",
    "OsqpBackend",
    "PiqpBackend",
    "HybridBackend",
    "make_solver",
    "with_backend",
    "ROW_EQ",
    "ROW_BOX",
    "ROW_GENERAL",
    "KKT_MODES",
]

def solvers() -> tuple[str, ...]:
    """Every registered local-QP backend (swarm/core/registry.py, kind "solver"): the three below,
    then any an installed package adds through the `swarm.solvers` entry-point group."""
    return registry.names("solver")

KKT_MODES = ("auto", "sparse", "multistage")
MULTISTAGE_MIN = 40  # variables per knot from which PIQP's multistage KKT solver is used ("auto")
ROW_EQ, ROW_BOX, ROW_GENERAL = 0, 1, 2  # row kinds of a QPStructure

_OSQP_OK = {osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE}
_OSQP_CAPPED = osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED
_OSQP_MAX_ITER = osqp.SolverStatus.OSQP_MAX_ITER_REACHED
_OSQP_INACCURATE = osqp.SolverStatus.OSQP_SOLVED_INACCURATE
_NO_LIMIT = 1e10  # OSQP's default time_limit (s): none
MIN_SOLVE_S = 1e-3  # a solve started at or after its deadline still runs (one OSQP iteration, one PIQP step)


@dataclass(frozen=True)
class OsqpSettings:
    """OSQP's settings, recorded with every run (adaptive_rho_interval fixed for reproducibility)."""

    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    max_iter: int = 100_000
    adaptive_rho_interval: int = 25
    check_termination: int = 5
    scaling: int = 0  # Ruiz scaling off: halves the per-solve time on these problems (docs/sweeps/osqp_settings.md)
    polish: bool = False
    warm_starting: bool = True

    def __post_init__(self) -> None:
        if not (self.eps_abs >= 0 and self.eps_rel >= 0 and self.eps_abs + self.eps_rel > 0):
            raise ConfigError("osqp.eps_abs/eps_rel", (self.eps_abs, self.eps_rel), "both >= 0, not both 0")
        if self.max_iter < 1:
            raise ConfigError("osqp.max_iter", self.max_iter, ">= 1")

    def as_kwargs(self) -> dict:
        return dict(
            eps_abs=self.eps_abs,
            eps_rel=self.eps_rel,
            max_iter=self.max_iter,
            adaptive_rho_interval=self.adaptive_rho_interval,
            check_termination=self.check_termination,
            scaling=self.scaling,
            polishing=self.polish,
            warm_starting=self.warm_starting,
            verbose=False,
        )


@dataclass(frozen=True)
class PiqpSettings:
    """PIQP's settings, recorded with every run. `kkt`: how the KKT system is factorised:
    "sparse" (a general sparse LDL'), "multistage" (stage by stage, PIQP's sparse_multistage
    backend; the variables are ordered knot by knot: every copy's x_k, u_k and the slacks of
    knot k) or "auto": multistage when a knot holds at least `MULTISTAGE_MIN` variables on
    average (measured: MPC Dubins, 30 per knot, is faster sparse; trajopt, 48, and drones,
    66, are faster multistage; docs/sweeps/solver.md)."""

    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 250
    kkt: str = "auto"

    def __post_init__(self) -> None:
        if self.kkt not in KKT_MODES:
            raise ConfigError("piqp.kkt", self.kkt, f"one of {', '.join(KKT_MODES)}")
        if not (self.eps_abs > 0 and self.eps_rel >= 0):
            raise ConfigError("piqp.eps_abs/eps_rel", (self.eps_abs, self.eps_rel), "eps_abs > 0, eps_rel >= 0")
        if self.max_iter < 1:
            raise ConfigError("piqp.max_iter", self.max_iter, ">= 1")


@dataclass(frozen=True)
class SolverConfig:
    """Which backend solves every local QP of a run, with the settings of each.

    `hybrid`: warm-started OSQP capped at `hybrid_cap` iterations; a solve that reaches the
    cap without converging is solved again by PIQP on the same data, and OSQP is warm-started
    from PIQP's solution for the next solve."""

    backend: str = "piqp"
    osqp: OsqpSettings = field(default_factory=OsqpSettings)
    piqp: PiqpSettings = field(default_factory=PiqpSettings)
    hybrid_cap: int = 25  # docs/sweeps/solver.md: the trajopt replay's fastest mean (25 and 50 tie; 25 has the lower p95)

    def __post_init__(self) -> None:
        if self.backend not in solvers():
            registry.raise_problem("solver", self.backend)
            raise ConfigError("solver", self.backend, f"one of {', '.join(solvers())}")
        if self.hybrid_cap < 1:
            raise ConfigError("hybrid_cap", self.hybrid_cap, ">= 1 OSQP iterations")


@dataclass(frozen=True)
class QPStructure:
    """What stays fixed for the life of a local QP: sizes, A's pattern (COO entries, in the
    order of `QPData.a_vals`), the kind of every row and the stage (knot) of every variable."""

    n: int
    n_rows: int
    a_rows: np.ndarray  # (nnz,) row of every entry
    a_cols: np.ndarray  # (nnz,) column of every entry
    row_kind: np.ndarray  # (n_rows,) ROW_EQ (l = u), ROW_BOX (one entry, coefficient 1) or ROW_GENERAL
    var_stage: np.ndarray  # (n,) knot of every variable

    def __post_init__(self) -> None:
        # CSC order of the entries (by column, then row), as OSQP takes A
        order = np.lexsort((self.a_rows, self.a_cols))
        object.__setattr__(self, "csc_order", order)
        object.__setattr__(self, "csc_indices", self.a_rows[order])
        object.__setattr__(self, "csc_indptr", np.concatenate([[0], np.cumsum(np.bincount(self.a_cols, minlength=self.n))]))


@dataclass
class QPData:
    """One solve's values. `p_changed` / `a_changed`: P / A differ from the previous solve's."""

    p_diag: np.ndarray  # (n,)
    q: np.ndarray  # (n,)
    a_vals: np.ndarray  # (nnz,) in the structure's entry order
    l: np.ndarray  # (n_rows,)
    u: np.ndarray  # (n_rows,)
    p_changed: bool = True
    a_changed: bool = True


@dataclass
class Solution:
    """A backend's answer: `x` is None when it has no usable point."""

    x: np.ndarray | None
    status: str
    iterations: int
    capped: bool = False  # stopped by the deadline: the current iterate, not converged
    fallback: bool = False  # hybrid: the solve went on to PIQP


class QPBackend(Protocol):
    """A solver of the local QP: setup at the first solve, then update what changed and solve."""

    name: str

    def solve(self, data: QPData, time_limit_s: float | None) -> Solution:
        """Solve with the given data; `time_limit_s` (None: none) bounds this solve's time."""
        ...

    def warm_start(self, x: np.ndarray) -> None:
        """Start the next solve from primal x (a no-op for solvers that do not warm-start)."""
        ...

    @property
    def is_set_up(self) -> bool: ...


def _finite_x(x) -> np.ndarray | None:
    return x if x is not None and np.all(np.isfinite(x)) else None


class OsqpBackend:
    """The project's first path: one OSQP instance, updated in place and warm-started."""

    name = "osqp"

    @classmethod
    def of(cls, st: QPStructure, cfg: SolverConfig) -> OsqpBackend:
        return cls(st, cfg.osqp)

    def __init__(self, st: QPStructure, settings: OsqpSettings) -> None:
        self.st, self.settings = st, settings
        self._solver: osqp.OSQP | None = None
        self._time_limit = _NO_LIMIT
        self._last_status = None
        self._last_iter = 0

    @property
    def is_set_up(self) -> bool:
        return self._solver is not None

    def _matrices(self, data: QPData) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        n, st = self.st.n, self.st
        P = sp.csc_matrix((data.p_diag, np.arange(n), np.arange(n + 1)), shape=(n, n))
        A = sp.csc_matrix((data.a_vals[st.csc_order], st.csc_indices, st.csc_indptr), shape=(st.n_rows, n))
        return P, A

    def solve(self, data: QPData, time_limit_s: float | None) -> Solution:
        if self._solver is None:
            P, A = self._matrices(data)
            self._solver = osqp.OSQP()
            self._solver.setup(P, data.q, A, data.l, data.u, **self.settings.as_kwargs())
        else:
            kw: dict = {"q": data.q, "l": data.l, "u": data.u}
            if data.p_changed:
                kw["Px"] = data.p_diag.copy()
            if data.a_changed:
                kw["Ax"] = data.a_vals[self.st.csc_order]
            self._solver.update(**kw)
        limit = _NO_LIMIT if time_limit_s is None else max(time_limit_s, MIN_SOLVE_S)
        if limit != self._time_limit:
            self._solver.update_settings(time_limit=limit)
            self._time_limit = limit
        res = self._solver.solve(raise_error=False)
        sv = self._last_status = res.info.status_val
        self._last_iter = int(res.info.iter)
        capped = sv == _OSQP_CAPPED
        x = _finite_x(res.x) if (sv in _OSQP_OK or capped) else None
        return Solution(x=None if x is None else x.copy(), status=str(res.info.status), iterations=int(res.info.iter), capped=capped and x is not None)

    def last_hit_cap(self) -> bool:
        """The last solve ran to max_iter without OSQP's full convergence test passing
        (status "maximum iterations reached" or "solved inaccurate" at the cap)."""
        return self._last_status == _OSQP_MAX_ITER or (self._last_status == _OSQP_INACCURATE and self._last_iter >= self.settings.max_iter)

    def warm_start(self, x: np.ndarray, y: np.ndarray | None = None) -> None:
        if self._solver is not None:
            if y is None:
                self._solver.warm_start(x=x)
            else:
                self._solver.warm_start(x=x, y=y)


class PiqpBackend:
    """PIQP (a proximal interior-point method): exact to its tolerance in a nearly constant
    number of iterations, so without OSQP's long tail; it does not warm-start.

    Rows are split once: equality rows become A x = b, single-entry rows with coefficient 1
    become variable bounds, the rest h_l <= G x <= h_u. A row free on both sides (an FC-Opt
    prediction row out of range: all-zero coefficients) becomes 0 >= -1, which holds always
    and keeps the pattern. A deadline caps the iteration count from the time per iteration
    measured so far (PIQP has no time limit of its own); a capped solve returns its current
    iterate."""

    name = "piqp"

    @classmethod
    def of(cls, st: QPStructure, cfg: SolverConfig) -> PiqpBackend:
        return cls(st, cfg.piqp)

    def __init__(self, st: QPStructure, settings: PiqpSettings) -> None:
        import piqp

        self._piqp = piqp
        self.st, self.settings = st, settings
        n = st.n
        per_knot = n / (int(st.var_stage.max()) + 1)
        self.multistage = settings.kkt == "multistage" or (settings.kkt == "auto" and per_knot >= MULTISTAGE_MIN)
        # variable order: stage by stage (stable, so blocks keep their order within a stage)
        self.perm = np.argsort(st.var_stage, kind="stable") if self.multistage else np.arange(n)
        self.inv = np.empty(n, dtype=int)
        self.inv[self.perm] = np.arange(n)
        kind = st.row_kind
        ent_kind = kind[st.a_rows]
        self._eq_rows = np.nonzero(kind == ROW_EQ)[0]
        self._g_rows = np.nonzero(kind == ROW_GENERAL)[0]
        box_rows = np.nonzero(kind == ROW_BOX)[0]
        # box rows: exactly one entry each; its variable (in the permuted order)
        box_ent = np.nonzero(ent_kind == ROW_BOX)[0]
        if len(box_ent) != len(box_rows) or len(np.unique(st.a_rows[box_ent])) != len(box_rows):
            raise ConfigError("QP box rows", len(box_rows), "one entry per box row")
        by_row = box_ent[np.argsort(st.a_rows[box_ent])]
        self._box_rows = st.a_rows[by_row]
        self._box_ent = by_row
        self._box_vars = self.inv[st.a_cols[by_row]]
        if len(np.unique(self._box_vars)) != len(self._box_vars):
            raise ConfigError("QP box rows", len(box_rows), "at most one box row per variable")
        self._eq = self._block(ent_kind == ROW_EQ, self._eq_rows)
        self._g = self._block(ent_kind == ROW_GENERAL, self._g_rows)
        self._solver = None
        self._s_per_iter: float | None = None  # measured time of one PIQP iteration
        self._pending_p = self._pending_a = True

    @property
    def is_set_up(self) -> bool:
        return self._solver is not None

    def _block(self, sel: np.ndarray, rows: np.ndarray):
        """(entries in CSC order, indices, indptr, shape) of the sub-matrix of `rows`, permuted columns."""
        st = self.st
        ent = np.nonzero(sel)[0]
        rmap = np.full(st.n_rows, -1)
        rmap[rows] = np.arange(len(rows))
        r, c = rmap[st.a_rows[ent]], self.inv[st.a_cols[ent]]
        order = np.lexsort((r, c))
        indptr = np.concatenate([[0], np.cumsum(np.bincount(c, minlength=st.n))])
        return ent[order], r[order], indptr, (len(rows), st.n)

    def _csc(self, blk, vals: np.ndarray) -> sp.csc_matrix:
        ent, idx, ptr, shape = blk
        return sp.csc_matrix((vals[ent], idx, ptr), shape=shape)

    def _data(self, data: QPData, with_p: bool, with_a: bool) -> dict:
        n = self.st.n
        x_l = np.full(n, -np.inf)
        x_u = np.full(n, np.inf)
        x_l[self._box_vars] = data.l[self._box_rows]
        x_u[self._box_vars] = data.u[self._box_rows]
        h_l, h_u = data.l[self._g_rows], data.u[self._g_rows]
        free = np.isneginf(h_l) & np.isposinf(h_u)
        vals = data.a_vals
        if free.any():
            h_l = np.where(free, -1.0, h_l)
            vals = vals.copy()
            vals[np.isin(self.st.a_rows, self._g_rows[free])] = 0.0
        kw = {"c": data.q[self.perm], "b": data.l[self._eq_rows], "h_l": h_l, "h_u": h_u, "x_l": x_l, "x_u": x_u}
        if with_p:
            kw["P"] = sp.csc_matrix((data.p_diag[self.perm], np.arange(n), np.arange(n + 1)), shape=(n, n))
        if with_a:
            kw["A"] = self._csc(self._eq, vals)
            kw["G"] = self._csc(self._g, vals)
        return kw

    def note_changes(self, data: QPData) -> None:
        """Remember that P / A changed in a solve this backend did not see (the hybrid)."""
        self._pending_p |= data.p_changed
        self._pending_a |= data.a_changed

    def solve(self, data: QPData, time_limit_s: float | None) -> Solution:
        piqp = self._piqp
        if self._solver is None:
            self._solver = piqp.SparseSolver()
            s = self._solver.settings
            s.eps_abs, s.eps_rel, s.max_iter, s.verbose = self.settings.eps_abs, self.settings.eps_rel, self.settings.max_iter, False
            if self.multistage:
                s.kkt_solver = piqp.KKTSolver.sparse_multistage
            kw = self._data(data, True, True)
            self._solver.setup(kw.pop("P"), kw.pop("c"), kw.pop("A"), kw.pop("b"), kw.pop("G"), kw.pop("h_l"), kw.pop("h_u"), kw.pop("x_l"), kw.pop("x_u"))
        else:
            self._solver.update(**self._data(data, data.p_changed or self._pending_p, data.a_changed or self._pending_a))
        self._pending_p = self._pending_a = False
        cap = self.settings.max_iter
        if time_limit_s is not None and time_limit_s <= 0:
            cap = 1  # the deadline has passed: one step, as OSQP's minimum run
        elif time_limit_s is not None and self._s_per_iter is not None:
            cap = int(min(cap, max(1, time_limit_s // self._s_per_iter)))
        self._solver.settings.max_iter = cap
        t0 = time.perf_counter()
        status = self._solver.solve()
        r = self._solver.result
        it = int(r.info.iter)
        if it > 0:
            per = (time.perf_counter() - t0) / it
            self._s_per_iter = per if self._s_per_iter is None else 0.8 * self._s_per_iter + 0.2 * per
        capped = status == piqp.PIQP_MAX_ITER_REACHED and cap < self.settings.max_iter
        ok = status == piqp.PIQP_SOLVED or capped
        xp = _finite_x(np.asarray(r.x)) if ok else None
        x = None if xp is None else xp[self.inv]
        return Solution(x=x, status=str(status).split(".")[-1], iterations=it, capped=capped and x is not None)

    def duals_for_osqp(self) -> np.ndarray:
        """The last solution's multipliers in OSQP's convention (one y per row of A, > 0 where an
        upper bound is active, < 0 at a lower bound)."""
        r, y = self._solver.result, np.zeros(self.st.n_rows)
        y[self._eq_rows] = np.asarray(r.y)
        y[self._g_rows] = np.asarray(r.z_u) - np.asarray(r.z_l)
        y[self._box_rows] = (np.asarray(r.z_bu) - np.asarray(r.z_bl))[self._box_vars]
        return y

    def warm_start(self, x: np.ndarray) -> None:
        pass


class HybridBackend:
    """Warm-started OSQP with an iteration cap; the rare solve that reaches the cap without
    converging goes to PIQP on the same data, and OSQP restarts from PIQP's solution."""

    name = "hybrid"

    @classmethod
    def of(cls, st: QPStructure, cfg: SolverConfig) -> HybridBackend:
        return cls(st, cfg)

    def __init__(self, st: QPStructure, cfg: SolverConfig) -> None:
        self.osqp = OsqpBackend(st, replace(cfg.osqp, max_iter=min(cfg.osqp.max_iter, cfg.hybrid_cap)))
        self.piqp = PiqpBackend(st, cfg.piqp)
        self.fallbacks = 0

    @property
    def is_set_up(self) -> bool:
        return self.osqp.is_set_up

    def solve(self, data: QPData, time_limit_s: float | None) -> Solution:
        t0 = time.perf_counter()
        first = self.osqp.solve(data, time_limit_s)
        if not self.osqp.last_hit_cap():
            self.piqp.note_changes(data)
            return first
        left = None if time_limit_s is None else time_limit_s - (time.perf_counter() - t0)
        second = self.piqp.solve(data, left)
        if second.x is None:  # PIQP found nothing better: OSQP's answer stands (not usable either)
            return Solution(x=None, status=f"{first.status}; piqp: {second.status}", iterations=first.iterations + second.iterations, fallback=True)
        self.fallbacks += 1
        self.osqp.warm_start(second.x, self.piqp.duals_for_osqp())
        return Solution(x=second.x, status=f"piqp: {second.status}", iterations=first.iterations + second.iterations, capped=second.capped, fallback=True)

    def warm_start(self, x: np.ndarray) -> None:
        self.osqp.warm_start(x)


def with_backend(cfg: SolverConfig, name: str | None, option: str = "solver") -> SolverConfig:
    """`cfg` with its backend replaced by `name` (None keeps it); the settings of every
    backend stay the family's."""
    if name is None:
        return cfg
    if name not in solvers():
        registry.raise_problem("solver", name)
        raise ConfigError(option, name, f"one of {', '.join(solvers())}")
    return replace(cfg, backend=name)


def make_solver(st: QPStructure, cfg: SolverConfig) -> QPBackend:
    """The registered backend `cfg.backend` for a QP of structure `st` (a solver plug-in's factory
    is `factory(structure, config)`)."""
    return registry.make("solver", cfg.backend, st, cfg, what="solver")
