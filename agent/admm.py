"""The transport-free ADMM agent: one method per phase, messages in, messages out.

Phases of iteration t (DESIGN §2): `local_update(t)` -> copies to owners (round lg),
`global_update(t)` -> consensus values to holders (round gl), `dual_update(t)`.
`receive(msg)` may be called at any time; the agent keeps the newest message per link
and measures staleness itself when it consumes one. FC-Opt has the same interface.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agent.local_qp import LocalQP, SolverConfig, StageCost, collision_normals
from agent.messages import ConsensusMsg, CopyMsg, Message, PlanMsg
from agent.models import DynamicsModel
from agent.policies import ADMM_METHODS, PenaltyPolicy, make_policy
from swarm.errors import ConfigError

__all__ = ["ADMMConfig", "ADMMAgent", "FCAgent", "IterationStats", "make_agent", "GLOBAL_UPDATES", "PIN_STAMP"]

GLOBAL_UPDATES = ("full", "avg")
# stamp of a pinned neighbour's data: always fresh (staleness 0), newer than any message
PIN_STAMP = np.iinfo(np.int64).max // 4


@dataclass(frozen=True)
class ADMMConfig:
    """Everything an agent needs besides its data; shared by all agents of a run."""

    method: str = "da"
    rho_x: float = 0.1
    rho_u: float = 0.001
    d_max: int = 0
    sqp_steps: int = 5
    global_update: str = "full"
    r_min: float = 0.5
    margin: float = 0.1
    fc_activation: float = 3.0  # FC-Opt: prediction rows where closer than this many r_min
    relin_tol: float = 1e-2  # skip a re-linearisation (and its refactorisation) that moves no normal more
    soft_collisions: float | None = None  # None: hard collision rows; w: exact-L1 soft rows (MPC)
    warm_shift: bool = False  # MPC: warm-start the solver at each new step from the shifted plan
    solver: SolverConfig = field(default_factory=SolverConfig)  # local-QP backend and its settings

    def __post_init__(self) -> None:
        from agent.policies import METHODS

        if self.method not in METHODS:
            raise ConfigError("method", self.method, f"one of {', '.join(METHODS)}")
        if self.global_update not in GLOBAL_UPDATES:
            raise ConfigError("global_update", self.global_update, "'full' or 'avg'")
        if self.sqp_steps < 1:
            raise ConfigError("sqp_steps", self.sqp_steps, ">= 1")
        if not (self.rho_x > 0 and self.rho_u > 0):
            raise ConfigError("rho_x/rho_u", (self.rho_x, self.rho_u), "both > 0")
        if self.d_max < 0:
            raise ConfigError("d_max", self.d_max, ">= 0")
        if not self.r_min > 0:
            raise ConfigError("r_min", self.r_min, "> 0")
        if self.margin < 0:
            raise ConfigError("margin", self.margin, ">= 0")
        if self.soft_collisions is not None and not self.soft_collisions > 0:
            raise ConfigError("soft_collisions", self.soft_collisions, "a weight > 0, or None for hard rows")

    @property
    def rhs(self) -> float:
        return self.r_min + self.margin


@dataclass
class IterationStats:
    """What one agent measured in one iteration."""

    primal: float = 0.0
    dual: float = 0.0
    stale_gl: list[int] = field(default_factory=list)  # staleness of z consumed by the dual update
    stale_lg: list[int] = field(default_factory=list)  # staleness of copies consumed by the global update
    solve_ms: list[float] = field(default_factory=list)
    qp_iters: list[int] = field(default_factory=list)
    failures: int = 0
    rho: list[float] = field(default_factory=list)


def _shift(a: np.ndarray) -> np.ndarray:
    """Drop the first knot, repeat the last: a plan moved one control step forward."""
    return np.concatenate([a[1:], a[-1:]], axis=0)


def _pairs(m: int) -> list[tuple[int, int]]:
    return [(a, b) for a in range(m) for b in range(a + 1, m)]


class _Base:
    """Shared state of an agent: its neighbourhood, the copies' data and the QP."""

    def __init__(
        self,
        agent_id: int,
        model: DynamicsModel,
        K: int,
        cost: StageCost,
        neighbours: list[int],
        x0: np.ndarray,
        x_init: np.ndarray,
        u_init: np.ndarray,
        cfg: ADMMConfig,
    ) -> None:
        if not neighbours or neighbours[0] != agent_id:
            raise ConfigError("neighbours", neighbours, f"a list starting with the agent itself ({agent_id})")
        self.id = agent_id
        self.model, self.K, self.cost, self.cfg = model, K, cost, cfg
        self.nbrs = list(neighbours)
        self.index = {j: c for c, j in enumerate(self.nbrs)}
        m = len(self.nbrs)
        if x0.shape != (m, model.nx) or x_init.shape != (m, K + 1, model.nx) or u_init.shape != (m, K, model.nu):
            raise ConfigError("initial data shapes", (x0.shape, x_init.shape, u_init.shape), f"({m},nx), ({m},K+1,nx), ({m},K,nu)")
        self.x0 = np.array(x0, dtype=float)
        self.X = np.array(x_init, dtype=float)
        self.U = np.array(u_init, dtype=float)
        self.stats = IterationStats()
        self.history: list[IterationStats] = []
        self.failures = 0
        self.step_failed = False  # a local solve of the current planning step failed
        self.last_ok = True  # the latest local solve succeeded: the plan is feasible
        # MPC: neighbours whose agent is gone (or not yet back): their robot still moves in the
        # world, so it stays in the neighbourhood for collision avoidance, its trajectory fixed
        # to the prediction given at the re-base; no message goes to or is awaited from it
        self.pinned: frozenset[int] = frozenset()

    def _pinned_mask(self) -> np.ndarray:
        return np.array([j in self.pinned for j in self.nbrs], dtype=bool)

    def restart_at(self, t0: int) -> None:
        """An agent that starts planning at iteration t0 > 0 (it joined a running MPC run late):
        its initial guesses stand in with stamp t0 - 1, as a new neighbour's do at a re-base,
        not -1, which would count every iteration it missed as staleness."""
        for name in ("z_stamp", "c_stamp", "pred_stamp"):
            st = getattr(self, name, None)
            if st is not None:
                st[st < t0 - 1] = t0 - 1

    def _fallback_normals(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        pos = np.array(self.model.pos_idx)
        d = self.x0[a][:, pos] - self.x0[b][:, pos]
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        e = np.zeros_like(d)
        e[:, 0] = 1.0
        return np.where(n > 1e-9, d / np.maximum(n, 1e-12), e)

    def _set_dynamics(self, qp: LocalQP, X: np.ndarray, U: np.ndarray, copies: range) -> None:
        A, B, cc = self.model.linearize(X[copies.start : copies.stop], U[copies.start : copies.stop])  # every copy in one call
        for k, c in enumerate(copies):
            qp.set_dynamics(A[k], B[k], cc[k], copy=c)

    def plan(self) -> tuple[np.ndarray, np.ndarray]:
        """The agent's own trajectory (its copy of itself): what it would execute."""
        return self.X[0].copy(), self.U[0].copy()

    def end_iteration(self) -> IterationStats:
        s = self.stats
        self.history.append(s)
        self.stats = IterationStats()
        return s

    # ---- shared by the receding-horizon rebase of every agent kind -----------------------
    def carried(self, neighbours: list[int], pinned: frozenset[int] = frozenset(), fresh_own: bool = False) -> list[bool]:
        """Per neighbour of the next step: is its data carried over (shifted) by `rebase`? Only the
        others (new, pinned now or pinned before) start from the guess, so only they need one;
        with `fresh_own` (a new task) the agent's own plan starts from its guess too."""
        pinned = frozenset(pinned) & frozenset(neighbours[1:])
        keep = [j in self.index and j not in pinned and j not in self.pinned for j in neighbours]
        keep[0] = keep[0] and not fresh_own
        return keep

    def _check_step_neighbours(self, neighbours: list[int]) -> int:
        """A new step keeps the neighbourhood size and the agent first; returns that size."""
        m = len(self.nbrs)
        if len(neighbours) != m or neighbours[0] != self.id:
            raise ConfigError("neighbours", neighbours, f"{m} ids starting with {self.id}")
        return m

    def _reanchor(self, x0: np.ndarray, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Re-anchor every copy's reference (in place) at its observed state; returns the
        initial states as the references start (headings unwrapped next to the plans)."""
        for c in range(len(X)):
            X[c], U[c] = self.model.reanchor(x0[c], X[c], U[c])
        return X[:, 0]

    def _set_own_cost(self, cost: StageCost | None) -> None:
        if cost is not None:
            self.cost = cost
            self.qp.set_cost(0, cost)


class ADMMAgent(_Base):
    """Consensus-ADMM agent for DA, LB, FP and RB (the policy is the only difference)."""

    def __init__(
        self,
        agent_id: int,
        model: DynamicsModel,
        K: int,
        cost: StageCost,
        neighbours: list[int],
        holders: list[int],
        x0: np.ndarray,
        x_init: np.ndarray,
        u_init: np.ndarray,
        cfg: ADMMConfig,
        policy: PenaltyPolicy | None = None,
        x_bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        super().__init__(agent_id, model, K, cost, neighbours, x0, x_init, u_init, cfg)
        if agent_id not in holders:
            raise ConfigError("holders", holders, f"a list containing the agent itself ({agent_id})")
        self.policy = policy or make_policy(cfg.method, cfg.rho_x, cfg.rho_u, cfg.d_max)
        m = len(self.nbrs)
        self.qp = LocalQP(model, K, m, {0: cost}, _pairs(m), solver=cfg.solver, relin_tol=cfg.relin_tol, x_bounds=x_bounds, soft_collisions=cfg.soft_collisions)
        if model.linear:
            self._set_dynamics(self.qp, self.X, self.U, range(m))
        for c in range(m):
            self.qp.set_initial_state(c, self.x0[c])
        self._pair_a = np.array([a for a, _ in self.qp.pairs], dtype=int)
        self._pair_b = np.array([b for _, b in self.qp.pairs], dtype=int)
        self.Y = np.zeros_like(self.X)
        self.L = np.zeros_like(self.U)
        # latest consensus values held per neighbour, and their stamps (-1 = initial guess)
        self.Z = self.X.copy()
        self.W = self.U.copy()
        self.z_stamp = np.full(m, -1, dtype=int)
        # snapshot consumed by the last dual update, reused by the next local update
        self.Zs, self.Ws = self.Z.copy(), self.W.copy()
        self.rho, self.mu = self.policy.local(np.zeros(m, dtype=int))
        # owner side: newest copy of me from every holder
        self.holders = list(holders)
        self.hindex = {j: c for c, j in enumerate(self.holders)}
        h = len(self.holders)
        own_x, own_u = self.X[0], self.U[0]
        self.cx = np.tile(own_x, (h, 1, 1))
        self.cu = np.tile(own_u, (h, 1, 1))
        self.cy = np.zeros_like(self.cx)
        self.cl = np.zeros_like(self.cu)
        r0, m0 = self.policy.local(np.zeros(1, dtype=int))
        self.c_rho = np.full(h, float(r0[0]))
        self.c_mu = np.full(h, float(m0[0]))
        self.c_stamp = np.full(h, -1, dtype=int)
        self.z_own, self.w_own = own_x.copy(), own_u.copy()

    # ---- receding horizon -------------------------------------------------------------------
    def rebase(
        self,
        t0: int,
        neighbours: list[int],
        holders: list[int],
        x0: np.ndarray,
        x_guess: np.ndarray,
        u_guess: np.ndarray,
        cost: StageCost | None = None,
        pinned: frozenset[int] = frozenset(),
        fresh_own: bool = False,
    ) -> None:
        """Start a new MPC step at global iteration t0 from observed states x0 (m, nx).

        Neighbours kept from the last step keep their copies, duals and held consensus
        values, shifted one knot forward (warm start), and their stamps, so staleness keeps
        counting across steps. New neighbours start from the guess with stamp t0 - 1.
        `pinned` neighbours (their agent is gone) are the guess, held fixed: inputs boxed to
        it, consensus value equal to it and always fresh, no copies to them; a pinned
        neighbour that comes back starts afresh, like a new one. `fresh_own` (the agent was given
        a new goal): its own copy and consensus value restart from the guess too.
        """
        m = self._check_step_neighbours(neighbours)
        pinned = frozenset(pinned) & frozenset(neighbours[1:])
        was_pinned = self.pinned
        if self.id not in holders:
            raise ConfigError("holders", holders, f"a list containing {self.id}")
        old = {j: c for c, j in enumerate(self.nbrs)}
        keep = self.carried(neighbours, pinned, fresh_own)
        X, U = np.array(x_guess, float), np.array(u_guess, float)
        Y, L = np.zeros_like(X), np.zeros_like(U)
        Z, W = X.copy(), U.copy()
        zst = np.full(m, t0 - 1, dtype=int)
        for c, j in enumerate(neighbours):
            if not keep[c]:
                continue
            o = old[j]
            X[c], U[c] = _shift(self.X[o]), _shift(self.U[o])
            Y[c], L[c] = _shift(self.Y[o]), _shift(self.L[o])
            Z[c], W[c], zst[c] = _shift(self.Z[o]), _shift(self.W[o]), self.z_stamp[o]
        x0 = self._reanchor(x0, X, U)
        self.nbrs, self.index = list(neighbours), {j: c for c, j in enumerate(neighbours)}
        self.pinned = pinned
        for c, j in enumerate(neighbours):
            if j in pinned:
                Z[c], W[c], zst[c] = X[c], U[c], PIN_STAMP
        self.x0 = np.array(x0, float)
        self.X, self.U, self.Y, self.L, self.Z, self.W, self.z_stamp = X, U, Y, L, Z, W, zst
        self.Zs, self.Ws = Z.copy(), W.copy()
        self.rho, self.mu = self.policy.local(np.maximum((t0 - 1) - zst, 0))
        for c, j in enumerate(neighbours):
            self.qp.set_initial_state(c, self.x0[c])
            if j in pinned:
                self.qp.set_input_box(c, U[c], U[c])
            elif pinned or was_pinned:  # boxes belong to copy slots: free every other slot
                self.qp.set_input_box(c)
        self._set_own_cost(cost)
        # owner side
        oldh = {j: h for h, j in enumerate(self.holders)}
        h = len(holders)
        own_x, own_u = X[0], U[0]
        cx, cu = np.tile(own_x, (h, 1, 1)), np.tile(own_u, (h, 1, 1))
        cy, cl = np.zeros_like(cx), np.zeros_like(cu)
        r0, m0 = self.policy.local(np.zeros(1, dtype=int))
        c_rho, c_mu = np.full(h, float(r0[0])), np.full(h, float(m0[0]))
        c_stamp = np.full(h, t0 - 1, dtype=int)
        for k, j in enumerate(holders):
            o = oldh.get(j)
            if o is None:
                continue
            cx[k], cu[k], cy[k], cl[k] = _shift(self.cx[o]), _shift(self.cu[o]), _shift(self.cy[o]), _shift(self.cl[o])
            c_rho[k], c_mu[k], c_stamp[k] = self.c_rho[o], self.c_mu[o], self.c_stamp[o]
        self.holders, self.hindex = list(holders), {j: k for k, j in enumerate(holders)}
        self.cx, self.cu, self.cy, self.cl = cx, cu, cy, cl
        self.c_rho, self.c_mu, self.c_stamp = c_rho, c_mu, c_stamp
        self.z_own, self.w_own = (X[0].copy(), U[0].copy()) if fresh_own else (_shift(self.z_own), _shift(self.w_own))
        self.step_failed = False
        if self.cfg.warm_shift:
            self.qp.warm_start_primal(self.X, self.U)

    # ---- phase 1: local update ------------------------------------------------------------
    def local_update(self, t: int) -> list[CopyMsg]:
        qp, cfg = self.qp, self.cfg
        qp.set_penalties(self.rho, self.mu)
        qp.set_linear_terms(self.Zs, self.Ws, self.Y, self.L)
        Xr, Ur = self.X, self.U
        pos = np.array(self.model.pos_idx)
        a, b = self._pair_a, self._pair_b
        for _ in range(cfg.sqp_steps):
            if not self.model.linear:
                self._set_dynamics(qp, Xr, Ur, range(len(self.nbrs)))
                qp.set_trust_region(Xr)
            if len(a):
                pa = Xr[a][:, 1:, :][..., pos]
                pb = Xr[b][:, 1:, :][..., pos]
                fb = np.broadcast_to(self._fallback_normals(a, b)[:, None, :], pa.shape)
                qp.set_pair_rows(collision_normals(pa, pb, fb), cfg.rhs)
            res = qp.solve()
            self.stats.solve_ms.append(res.solve_ms)
            self.stats.qp_iters.append(res.iterations)
            if not res.ok:
                self.stats.failures += 1
                self.failures += 1
                self.step_failed = True
                break
            Xr, Ur = res.x, res.u
            if res.capped:  # the deadline has passed: no time for another SQP step
                break
        self.last_ok = res.ok
        self.X, self.U = Xr, Ur
        return [
            CopyMsg(self.id, j, t, self.X[c], self.U[c], self.Y[c].copy(), self.L[c].copy(), float(self.rho[c]), float(self.mu[c]))
            for c, j in enumerate(self.nbrs)
            if j not in self.pinned
        ]

    # ---- receiving --------------------------------------------------------------------------
    def receive(self, msg: Message) -> None:
        if isinstance(msg, CopyMsg):
            h = self.hindex.get(msg.src)
            if h is None or msg.dst != self.id or msg.it <= self.c_stamp[h]:
                return
            self.cx[h], self.cu[h], self.cy[h], self.cl[h] = msg.x, msg.u, msg.y, msg.lam
            self.c_rho[h], self.c_mu[h], self.c_stamp[h] = msg.rho, msg.mu, msg.it
        elif isinstance(msg, ConsensusMsg):
            c = self.index.get(msg.src)
            if c is None or msg.dst != self.id or msg.it <= self.z_stamp[c]:
                return
            self.Z[c], self.W[c], self.z_stamp[c] = msg.z, msg.w, msg.it

    # ---- phase 2: global update (as owner) ----------------------------------------------------
    def global_update(self, t: int) -> list[ConsensusMsg]:
        d = np.maximum(t - self.c_stamp, 0)
        rh, mh = self.policy.global_weights(d, self.c_rho, self.c_mu)
        self.stats.stale_lg.extend(int(v) for h, v in enumerate(d) if self.holders[h] != self.id)
        if self.cfg.global_update == "avg":
            wr, wm = (np.ones_like(rh), np.ones_like(mh)) if self.policy.equal_weights_in_avg() else (rh, mh)
            z = np.einsum("h,hkn->kn", wr, self.cx) / wr.sum()
            w = np.einsum("h,hkn->kn", wm, self.cu) / wm.sum()
        else:
            z = (self.cy.sum(0) + np.einsum("h,hkn->kn", rh, self.cx)) / rh.sum()
            w = (self.cl.sum(0) + np.einsum("h,hkn->kn", mh, self.cu)) / mh.sum()
        self.z_own, self.w_own = z, w
        return [ConsensusMsg(self.id, j, t, z, w) for j in self.holders]

    # ---- phase 3: dual update ---------------------------------------------------------------------
    def dual_update(self, t: int) -> None:
        d = np.maximum(t - self.z_stamp, 0)
        rho, mu = self.policy.local(d)
        Z, W = self.Z.copy(), self.W.copy()
        rx = self.X - Z
        ru = self.U - W
        self.Y += rho[:, None, None] * rx
        self.L += mu[:, None, None] * ru
        dz = Z - self.Zs
        dw = W - self.Ws
        primal = float(np.linalg.norm(rx) + np.linalg.norm(ru))
        dual = float(np.linalg.norm(rho[:, None, None] * dz) + np.linalg.norm(mu[:, None, None] * dw))
        st = self.stats
        st.primal, st.dual = primal, dual
        pin = self._pinned_mask()
        st.stale_gl.extend(int(v) for v, p in zip(d[1:], pin[1:]) if not p)
        fresh = d == 0
        rf = float(np.linalg.norm(rx[fresh]) + np.linalg.norm(ru[fresh]))
        sf = float(np.linalg.norm(rho[fresh, None, None] * dz[fresh]) + np.linalg.norm(mu[fresh, None, None] * dw[fresh]))
        self.policy.observe(rf, sf)
        self.Zs, self.Ws = Z, W
        self.rho, self.mu = self.policy.local(d)
        st.rho = [float(v) for v in self.rho]


class FCAgent(_Base):
    """FC-Opt: plan alone against neighbours' latest predictions held fixed; no consensus."""

    def __init__(
        self,
        agent_id: int,
        model: DynamicsModel,
        K: int,
        cost: StageCost,
        neighbours: list[int],
        x0: np.ndarray,
        x_init: np.ndarray,
        u_init: np.ndarray,
        cfg: ADMMConfig,
        x_bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        super().__init__(agent_id, model, K, cost, neighbours, x0, x_init, u_init, cfg)
        self.qp = LocalQP(model, K, 1, {0: cost}, [], n_fixed=len(self.nbrs) - 1, solver=cfg.solver, x_bounds=x_bounds, soft_collisions=cfg.soft_collisions)
        if model.linear:
            self._set_dynamics(self.qp, self.X, self.U, range(1))
        self.qp.set_initial_state(0, self.x0[0])
        self.qp.set_penalties(np.zeros(1), np.zeros(1))
        self.pred_stamp = np.full(len(self.nbrs), -1, dtype=int)

    def rebase(
        self,
        t0: int,
        neighbours: list[int],
        holders: list[int],
        x0: np.ndarray,
        x_guess: np.ndarray,
        u_guess: np.ndarray,
        cost: StageCost | None = None,
        pinned: frozenset[int] = frozenset(),
        fresh_own: bool = False,
    ) -> None:
        """New MPC step: own plan shifted, kept neighbours' predictions shifted, new ones guessed;
        `pinned` neighbours (agent gone) keep the guess for the whole step, no plans exchanged;
        `fresh_own` (a new goal): the own plan restarts from its guess."""
        m = self._check_step_neighbours(neighbours)
        pinned = frozenset(pinned) & frozenset(neighbours[1:])
        old = {j: c for c, j in enumerate(self.nbrs)}
        keep = self.carried(neighbours, pinned, fresh_own)
        X, U = np.array(x_guess, float), np.array(u_guess, float)
        st = np.full(m, t0 - 1, dtype=int)
        for c, j in enumerate(neighbours):
            if keep[c]:
                o = old[j]
                X[c], U[c], st[c] = _shift(self.X[o]), _shift(self.U[o]), self.pred_stamp[o]
        x0 = self._reanchor(x0, X, U)
        for c, j in enumerate(neighbours):
            if j in pinned:
                st[c] = PIN_STAMP
        self.pinned = pinned
        self.nbrs, self.index = list(neighbours), {j: c for c, j in enumerate(neighbours)}
        self.x0, self.X, self.U, self.pred_stamp = np.array(x0, float), X, U, st
        self.qp.set_initial_state(0, self.x0[0])
        self._set_own_cost(cost)
        self.step_failed = False
        if self.cfg.warm_shift:
            self.qp.warm_start_primal(self.X[:1], self.U[:1])

    def local_update(self, t: int) -> list[PlanMsg]:
        qp, cfg = self.qp, self.cfg
        pos = np.array(self.model.pos_idx)
        Xr, Ur = self.X[:1], self.U[:1]
        others = np.arange(1, len(self.nbrs))
        d = np.maximum(t - 1 - self.pred_stamp[1:], 0)
        self.stats.stale_gl.extend(int(v) for v, p in zip(d, self._pinned_mask()[1:]) if not p)
        for _ in range(cfg.sqp_steps):
            if not self.model.linear:
                self._set_dynamics(qp, Xr, Ur, range(1))
                qp.set_trust_region(Xr)
            if len(others):
                p0 = np.broadcast_to(Xr[0][1:][:, pos], (len(others), self.K, len(pos)))
                pj = self.X[others][:, 1:, :][..., pos]
                fb = np.broadcast_to(self._fallback_normals(np.zeros(len(others), int), others)[:, None, :], pj.shape)
                n = collision_normals(p0, pj, fb)
                dist = np.linalg.norm(p0 - pj, axis=-1)
                active = dist < cfg.fc_activation * cfg.r_min
                rhs = cfg.rhs + np.einsum("okd,okd->ok", n, pj)
                qp.set_fixed_rows(n, rhs, active)
            res = qp.solve()
            self.stats.solve_ms.append(res.solve_ms)
            self.stats.qp_iters.append(res.iterations)
            if not res.ok:
                self.stats.failures += 1
                self.failures += 1
                self.step_failed = True
                break
            Xr, Ur = res.x, res.u
            if res.capped:  # the deadline has passed: no time for another SQP step
                break
        self.last_ok = res.ok
        self.X[0], self.U[0] = Xr[0], Ur[0]
        return [PlanMsg(self.id, j, t, self.X[0].copy(), self.U[0].copy()) for j in self.nbrs[1:] if j not in self.pinned]

    def receive(self, msg: Message) -> None:
        if isinstance(msg, PlanMsg) and msg.dst == self.id:
            c = self.index.get(msg.src)
            if c is None or c == 0 or msg.it <= self.pred_stamp[c]:
                return
            self.X[c], self.U[c], self.pred_stamp[c] = msg.x, msg.u, msg.it

    def global_update(self, t: int) -> list:
        return []

    def dual_update(self, t: int) -> None:
        pass


def make_agent(
    agent_id: int,
    model: DynamicsModel,
    K: int,
    cost: StageCost,
    neighbours: list[int],
    holders: list[int],
    x0: np.ndarray,
    x_init: np.ndarray,
    u_init: np.ndarray,
    cfg: ADMMConfig,
    x_bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> ADMMAgent | FCAgent:
    if cfg.method in ADMM_METHODS:
        return ADMMAgent(agent_id, model, K, cost, neighbours, holders, x0, x_init, u_init, cfg, x_bounds=x_bounds)
    if cfg.method == "fc":
        return FCAgent(agent_id, model, K, cost, neighbours, x0, x_init, u_init, cfg, x_bounds=x_bounds)
    raise ConfigError("method", cfg.method, f"a distributed method ({', '.join(ADMM_METHODS)}, fc)")
