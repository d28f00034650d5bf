"""FC-Opt: every agent plans alone against its neighbours' latest predictions, held fixed; no consensus."""

from __future__ import annotations

import numpy as np

from agent.base import PIN_STAMP, ADMMConfig, AgentBase, fallback_rollout, shift_plan
from agent.local_qp import LocalQP, StageCost, collision_normals
from agent.messages import ROUND_LG, Message, PlanMsg
from agent.models import DynamicsModel

__all__ = ["FCAgent"]


class FCAgent(AgentBase):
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
                X[c], U[c], st[c] = shift_plan(self.X[o]), shift_plan(self.U[o]), self.pred_stamp[o]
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
            if res.ok:
                Xr, Ur = res.x, res.u
            if not self._record_solve(res):
                break
        self.last_ok = res.ok
        if not res.ok and cfg.soft_collisions is None:
            # hard rows (Luis et al.'s FC-Opt): an infeasible QP is relaxed to the robot's fallback,
            # which the sim applies; the neighbours are told that, not a plan it will not follow
            Xr, Ur = (a[None] for a in fallback_rollout(self.model, self.x0[0], self.K))
        self.X[0], self.U[0] = Xr[0], Ur[0]
        return [PlanMsg(self.id, j, t, self.X[0].copy(), self.U[0].copy()) for j in self.nbrs[1:] if j not in self.pinned]

    def receive(self, msg: Message) -> bool:
        """Take a neighbour's prediction in; False when it is not one this step uses."""
        if isinstance(msg, PlanMsg) and msg.dst == self.id:
            c = self.index.get(msg.src)
            if c is None or c == 0 or msg.it <= self.pred_stamp[c]:
                return False
            self.X[c], self.U[c], self.pred_stamp[c] = msg.x, msg.u, msg.it
            return True
        return False

    def fresh(self, rnd: str, t: int, dead=frozenset()) -> bool:
        """Every neighbour's prediction of iteration t is in (lg); FC-Opt has no gl round."""
        if rnd == ROUND_LG:
            return all(s >= t or j in dead for j, s in zip(self.nbrs[1:], self.pred_stamp[1:]))
        return True

    def stale_sources(self, rnd: str) -> list[int]:
        return [] if rnd == ROUND_LG else list(self.nbrs[1:])

    def global_update(self, t: int) -> list:
        return []

    def dual_update(self, t: int) -> None:
        pass
