"""The transport-free ADMM agent: one method per phase, messages in, messages out.

Phases of iteration t (docs/architecture.md §2): `local_update(t)` -> copies to owners (round lg),
`global_update(t)` -> consensus values to holders (round gl), `dual_update(t)`.
`receive(msg)` may be called at any time; the agent keeps the newest message per link
and measures staleness itself when it consumes one. FC-Opt has the same interface.
"""

from __future__ import annotations

import numpy as np

from agent.base import GLOBAL_UPDATES, PIN_STAMP, ADMMConfig, AgentBase, IterationStats, copy_pairs, shift_plan
from agent.fc import FCAgent
from agent.local_qp import LocalQP, StageCost, collision_normals
from agent.messages import ROUND_LG, ConsensusMsg, CopyMsg, Message
from agent.models import DynamicsModel
from agent.policies import NOT_POLICIES, PenaltyPolicy, make_policy
from swarm.core.errors import ConfigError

__all__ = ["ADMMConfig", "ADMMAgent", "FCAgent", "IterationStats", "make_agent", "GLOBAL_UPDATES", "PIN_STAMP"]


class ADMMAgent(AgentBase):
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
        self.qp = LocalQP(model, K, m, {0: cost}, copy_pairs(m), solver=cfg.solver, relin_tol=cfg.relin_tol, x_bounds=x_bounds, soft_collisions=cfg.soft_collisions)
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
            X[c], U[c] = shift_plan(self.X[o]), shift_plan(self.U[o])
            Y[c], L[c] = shift_plan(self.Y[o]), shift_plan(self.L[o])
            Z[c], W[c], zst[c] = shift_plan(self.Z[o]), shift_plan(self.W[o]), self.z_stamp[o]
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
            cx[k], cu[k], cy[k], cl[k] = shift_plan(self.cx[o]), shift_plan(self.cu[o]), shift_plan(self.cy[o]), shift_plan(self.cl[o])
            c_rho[k], c_mu[k], c_stamp[k] = self.c_rho[o], self.c_mu[o], self.c_stamp[o]
        self.holders, self.hindex = list(holders), {j: k for k, j in enumerate(holders)}
        self.cx, self.cu, self.cy, self.cl = cx, cu, cy, cl
        self.c_rho, self.c_mu, self.c_stamp = c_rho, c_mu, c_stamp
        self.z_own, self.w_own = (X[0].copy(), U[0].copy()) if fresh_own else (shift_plan(self.z_own), shift_plan(self.w_own))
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
            if res.ok:
                Xr, Ur = res.x, res.u
            if not self._record_solve(res):
                break
        self.last_ok = res.ok
        self.X, self.U = Xr, Ur
        return [
            CopyMsg(self.id, j, t, self.X[c], self.U[c], self.Y[c].copy(), self.L[c].copy(), float(self.rho[c]), float(self.mu[c]))
            for c, j in enumerate(self.nbrs)
            if j not in self.pinned
        ]

    # ---- receiving --------------------------------------------------------------------------
    def receive(self, msg: Message) -> bool:
        """Take a message in; False when it is not for this step's data (not a holder's or
        neighbour's, not for me, or older than what is held)."""
        if isinstance(msg, CopyMsg):
            h = self.hindex.get(msg.src)
            if h is None or msg.dst != self.id or msg.it <= self.c_stamp[h]:
                return False
            self.cx[h], self.cu[h], self.cy[h], self.cl[h] = msg.x, msg.u, msg.y, msg.lam
            self.c_rho[h], self.c_mu[h], self.c_stamp[h] = msg.rho, msg.mu, msg.it
            return True
        if isinstance(msg, ConsensusMsg):
            c = self.index.get(msg.src)
            if c is None or msg.dst != self.id or msg.it <= self.z_stamp[c]:
                return False
            self.Z[c], self.W[c], self.z_stamp[c] = msg.z, msg.w, msg.it
            return True
        return False

    def fresh(self, rnd: str, t: int, dead=frozenset()) -> bool:
        """Every message of round `rnd` of iteration t is in (a peer in `dead` is not waited for):
        the copies of me from every holder (lg), the consensus values of every neighbour (gl)."""
        if rnd == ROUND_LG:
            return all(s >= t or j in dead for j, s in zip(self.holders, self.c_stamp))
        return all(s >= t or j in dead for j, s in zip(self.nbrs, self.z_stamp))

    def stale_sources(self, rnd: str) -> list[int]:
        """Whose messages the staleness values of round `rnd` in IterationStats refer to."""
        return [j for j in self.holders if j != self.id] if rnd == ROUND_LG else list(self.nbrs[1:])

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
    if cfg.method == "fc":
        return FCAgent(agent_id, model, K, cost, neighbours, x0, x_init, u_init, cfg, x_bounds=x_bounds)
    if cfg.method in NOT_POLICIES:
        raise ConfigError("method", cfg.method, "a distributed method (a penalty policy, or fc)")
    return ADMMAgent(agent_id, model, K, cost, neighbours, holders, x0, x_init, u_init, cfg, x_bounds=x_bounds)
