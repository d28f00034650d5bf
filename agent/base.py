"""What every agent kind shares: its configuration, its neighbourhood, the copies' data, the QP.

`ADMMAgent` (agent/admm.py: DA, LB, FP, RB) and `FCAgent` (agent/fc.py: FC-Opt) build on `AgentBase`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agent.local_qp import LocalQP, SolverConfig, StageCost
from agent.models import DynamicsModel
from agent.policies import methods
from swarm.core import registry
from swarm.core.errors import ConfigError

__all__ = ["ADMMConfig", "AgentBase", "IterationStats", "GLOBAL_UPDATES", "PIN_STAMP", "copy_pairs", "fallback_rollout", "shift_plan"]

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
        if self.method not in methods():
            registry.raise_problem("policy", self.method)  # a plug-in of that name that cannot serve says why
            raise ConfigError("method", self.method, f"one of {', '.join(methods())} (the swarm.policies plug-ins installed here included: a run's plug-in must be installed on every machine of the run)")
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
    capped: int = 0  # local solves stopped at their deadline (the solver's current iterate kept)


def fallback_rollout(model, x0: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """A robot without an agent: the sim applies its fallback every step, so predict exactly that
    (rolled out, then re-anchored so the last braking input keeps the speed in bounds)."""
    u = np.zeros((K, model.nu))
    x = np.empty((K + 1, model.nx))
    x[0] = x0
    for k in range(K):
        u[k] = model.fallback(x[k])
        x[k + 1] = model.step(x[k], u[k])
    return model.reanchor(x0, x, u)


def shift_plan(a: np.ndarray) -> np.ndarray:
    """Drop the first knot, repeat the last: a plan moved one control step forward."""
    return np.concatenate([a[1:], a[-1:]], axis=0)


def copy_pairs(m: int) -> list[tuple[int, int]]:
    """Every pair (a, b), a < b, of an agent's m copies: the pairs its local QP keeps apart."""
    return [(a, b) for a in range(m) for b in range(a + 1, m)]


class AgentBase:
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

    def _record_solve(self, res) -> bool:
        """Count one local solve of the SQP loop; True when the loop may go on (solved, and the
        deadline, if any, has not passed: no time for another SQP step)."""
        st = self.stats
        st.solve_ms.append(res.solve_ms)
        st.qp_iters.append(res.iterations)
        st.capped += int(bool(res.capped))
        if not res.ok:
            st.failures += 1
            self.failures += 1
            self.step_failed = True
        return res.ok and not res.capped

    def set_deadline(self, perf_s: float | None) -> None:
        """Stop the next local solves at this time.perf_counter() value (None: no deadline)."""
        self.qp.deadline = perf_s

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
