"""The fixed layout of a local QP: where every variable and row sits, and A's sparsity pattern.

`LocalQP` (agent/local_qp.py) owns the values; this is what does not change after setup: for
m copies of one model over horizon K, the variable blocks [x_0..x_K, u_0..u_{K-1}] of each
copy (then the collision slacks), and the rows in order: initial states, dynamics, input
boxes, finite state bounds (k=1..K), pair collision rows n.(p_a - p_b) >= r (k=1..K),
fixed-other rows n.p_0 >= b (k=1..K), then the slack rows s >= 0.
"""

from __future__ import annotations

import numpy as np

from agent.models import DynamicsModel
from agent.qp_solvers import ROW_BOX, ROW_EQ, ROW_GENERAL, QPStructure

__all__ = ["QPLayout"]


class QPLayout:
    """Row offsets, entry slices of A (in pattern order) and the COO pattern of one local QP."""

    def __init__(
        self,
        model: DynamicsModel,
        K: int,
        m: int,
        pairs: list[tuple[int, int]],
        n_fixed: int,
        x_bounds: tuple[np.ndarray, np.ndarray] | None,
        soft: bool,
    ) -> None:
        nx, nu = model.nx, model.nu
        self.K, self.m, self.nx, self.nu = K, m, nx, nu
        self.pairs, self.n_fixed = list(pairs), n_fixed
        self.nblk = (K + 1) * nx + K * nu
        self.n_main = m * self.nblk
        self.n_slack = (len(self.pairs) + n_fixed) * K if soft else 0
        self.n = self.n_main + self.n_slack
        self.pdim = len(model.pos_idx)
        self.pos = np.array(model.pos_idx)

        # Each block of rows is built as one array (entries in the same order as a loop over
        # copies, knots and entries would give); `nnz` counts the entries so far.
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        nnz = 0

        def add(r: np.ndarray, c: np.ndarray) -> None:
            nonlocal nnz
            rows.append(r.ravel())
            cols.append(c.ravel())
            nnz += r.size

        nblk = self.nblk
        copy0 = np.arange(m)[:, None, None] * nblk  # (m, 1, 1): start of each copy's block
        knots = np.arange(K)[None, :, None]  # (1, K, 1)
        xk = lambda k: copy0 + k * nx  # noqa: E731  start of x_k in every copy, k (1, K, 1)
        r0 = 0
        # initial conditions
        self.row_init = r0
        add(r0 + np.arange(m * nx), (copy0[:, 0] + np.arange(nx)).ravel())
        r0 += m * nx
        # dynamics: x_{k+1} - A_k x_k - B_k u_k = c_k
        if hasattr(model, "pattern"):
            amask, bmask = model.pattern()
        else:
            amask, bmask = model.A != 0, model.B != 0
        amask = amask | np.eye(nx, dtype=bool)
        self.ai, self.aj = np.nonzero(amask)
        self.bi, self.bj = np.nonzero(bmask)
        self.row_dyn = r0
        dyn_start = nnz
        base = r0 + (np.arange(m)[:, None, None] * K + knots) * nx  # (m, K, 1)
        u0 = copy0 + (K + 1) * nx + knots * nu  # start of u_k
        add(
            base + np.concatenate([np.arange(nx), self.ai, self.bi])[None, None, :],
            np.concatenate([xk(knots + 1) + np.arange(nx), xk(knots) + self.aj, u0 + self.bj], axis=2),
        )
        r0 += m * K * nx
        self.dyn_nnz = nx + len(self.ai) + len(self.bi)  # entries per dynamics row block
        self.dyn = slice(dyn_start, nnz)
        # input boxes
        self.row_inp = r0
        add(r0 + np.arange(m * K * nu), (copy0[:, 0] + (K + 1) * nx + np.arange(K * nu)).ravel())
        r0 += m * K * nu
        # state rows, k=1..K: finite bounds, plus the model's trust-region components (re-centred
        # on the reference every SQP step: a linearisation is only trusted near it)
        x_lo, x_hi = x_bounds if x_bounds is not None else (model.x_min, model.x_max)
        self.x_lo, self.x_hi = np.asarray(x_lo, dtype=float), np.asarray(x_hi, dtype=float)
        self.trust = dict(getattr(model, "trust_region", ()))
        has_row = np.isfinite(self.x_lo) | np.isfinite(self.x_hi)
        has_row[list(self.trust)] = True
        self.sb = np.nonzero(has_row)[0]  # the state components with rows
        self.row_sb = r0
        add(r0 + np.arange(m * K * len(self.sb)), xk(knots + 1) + self.sb[None, None, :])
        r0 += m * K * len(self.sb)
        # collision rows among copies: per pair and knot k=1..K, pdim entries on a, then on b
        self.row_col = r0
        col_start = nnz
        pd, npairs = self.pdim, len(self.pairs)
        if npairs:
            pa = np.array([a for a, _ in self.pairs])[:, None, None, None]
            pb = np.array([b for _, b in self.pairs])[:, None, None, None]
            kk = np.arange(1, K + 1)[None, :, None, None]
            side = np.concatenate([pa, pb], axis=2)  # (npairs, 1, 2, 1)
            prow = r0 + np.arange(npairs * K).reshape(npairs, K, 1, 1)
            add(np.broadcast_to(prow, (npairs, K, 2, pd)), side * nblk + kk * nx + self.pos[None, None, None, :])
            r0 += npairs * K
        self.col = slice(col_start, nnz)
        # fixed-other rows on copy 0
        self.row_fix = r0
        fix_start = nnz
        if n_fixed:
            frow = r0 + np.arange(n_fixed * K).reshape(n_fixed, K, 1)
            fcol = np.arange(1, K + 1)[None, :, None] * nx + self.pos[None, None, :]
            add(np.broadcast_to(frow, (n_fixed, K, pd)), np.broadcast_to(fcol, (n_fixed, K, pd)))
            r0 += n_fixed * K
        self.fix = slice(fix_start, nnz)
        # slacks: +s in every collision / fixed row, and rows s >= 0
        sl_start = nnz
        self.row_slack = r0
        if self.n_slack:
            ns = self.n_slack
            add(self.row_col + np.arange(ns), self.n_main + np.arange(ns))
            add(r0 + np.arange(ns), self.n_main + np.arange(ns))
            r0 += ns
        self.slack = slice(sl_start, nnz)
        self.n_rows = r0
        self.coo_rows, self.coo_cols = np.concatenate(rows), np.concatenate(cols)
        self.structure = QPStructure(self.n, self.n_rows, self.coo_rows, self.coo_cols, self._row_kinds(), self._var_stages())

    def _row_kinds(self) -> np.ndarray:
        """Equalities (initial states, dynamics), single-variable boxes (inputs, state bounds,
        slacks >= 0) and general rows (collision and fixed-other rows), by row."""
        kind = np.full(self.n_rows, ROW_BOX)
        kind[: self.row_inp] = ROW_EQ
        kind[self.row_col : self.row_fix + self.n_fixed * self.K] = ROW_GENERAL
        return kind

    def _var_stages(self) -> np.ndarray:
        """The knot of every variable: x_k and u_k of every copy, and the slacks of knot k."""
        K, nx, nu = self.K, self.nx, self.nu
        blk = np.concatenate([np.repeat(np.arange(K + 1), nx), np.repeat(np.arange(K), nu)])
        slack = np.arange(self.n_slack) % K + 1  # slack i sits in collision row i: knot i % K + 1
        return np.concatenate([np.tile(blk, self.m), slack])

    def constant_values(self) -> np.ndarray:
        """A's entries in pattern order with the constant ones set: the identities of the initial
        states, of x_{k+1} in the dynamics, of the boxes and of the slacks (the rest 0)."""
        nx, K, m = self.nx, self.K, self.m
        v = np.zeros(len(self.coo_rows))
        v[: m * nx] = 1.0
        v[self.dyn].reshape(m * K, self.dyn_nnz)[:, :nx] = 1.0
        v[self.dyn.stop : self.col.start] = 1.0  # input + state-bound identities
        v[self.slack] = 1.0
        return v

    def initial_bounds(self, u_min: np.ndarray, u_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(l, u) with the model's input and state boxes, free collision rows, slacks >= 0
        (initial-state and dynamics rows are set by their updates)."""
        K, m = self.K, self.m
        lo, hi = np.zeros(self.n_rows), np.zeros(self.n_rows)
        ni, nsb = K * self.nu, len(self.sb) * K
        lo[self.row_inp : self.row_inp + m * ni] = np.tile(u_min, m * K)
        hi[self.row_inp : self.row_inp + m * ni] = np.tile(u_max, m * K)
        lo[self.row_sb : self.row_sb + m * nsb] = np.tile(self.x_lo[self.sb], m * K)
        hi[self.row_sb : self.row_sb + m * nsb] = np.tile(self.x_hi[self.sb], m * K)
        ncol = (len(self.pairs) + self.n_fixed) * K
        lo[self.row_col : self.row_col + ncol] = -np.inf
        hi[self.row_col : self.row_col + ncol] = np.inf
        lo[self.row_slack : self.row_slack + self.n_slack] = 0.0
        hi[self.row_slack : self.row_slack + self.n_slack] = np.inf
        return lo, hi

    # ---- indices -----------------------------------------------------------------------
    def xsl(self, c: int) -> slice:
        s = c * self.nblk
        return slice(s, s + (self.K + 1) * self.nx)

    def usl(self, c: int) -> slice:
        s = c * self.nblk + (self.K + 1) * self.nx
        return slice(s, s + self.K * self.nu)
