"""The receding-horizon steps of an agent: neighbourhoods from observed states, holders, initial
guesses, the re-base at each new step and the step's command. Both runtimes (the in-process runner
and the agent process) take every control step through `StepTopology`, `begin_step` and
`step_command`, so they start and end every step the same way; only how the step's iterations
run between them differs (the engine's virtual clock, or the agent's phase scheduler)."""

from __future__ import annotations

import numpy as np

from agent.admm import ADMMConfig, make_agent
from agent.base import fallback_rollout  # here too: the runtimes take it from the MPC step's module
from agent.safety import safe_command

__all__ = ["StepTopology", "begin_step", "build_agent", "fallback_rollout", "goal_guess", "holders_of", "nearest_neighbourhoods", "neighbourhoods",
           "rebase_agent", "rollout_guess", "step_command"]


def nearest_neighbourhoods(pos: np.ndarray, k: int) -> list[list[int]]:
    """k nearest agents to each agent (self first), ties broken by index."""
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    out = []
    for i in range(len(pos)):
        order = sorted(range(len(pos)), key=lambda j: (j != i, d[i, j], j))
        out.append(order[:k])
    return out


def neighbourhoods(states: np.ndarray, pos_idx, k: int) -> list[list[int]]:
    return nearest_neighbourhoods(states[:, list(pos_idx)], min(k + 1, len(states)))


def holders_of(nbrs: list[list[int]], active=None) -> list[list[int]]:
    """P_j = {i : j in N_i}. With `active` (ids whose agents plan this step), only links between
    two active agents count: a robot without an agent holds no copies and is held by nobody."""
    P: list[list[int]] = [[i] for i in range(len(nbrs))]
    for i, nb in enumerate(nbrs):
        if active is not None and i not in active:
            continue
        for j in nb[1:]:
            if active is None or j in active:
                P[j].append(i)
    return P


def rollout_guess(model, x0: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """A neighbour's trajectory when nothing better is known: zero input from its state."""
    u = np.zeros((K, model.nu))
    x = np.empty((K + 1, model.nx))
    x[0] = x0
    for k in range(K):
        x[k + 1] = model.step(x[k], u[k])
    return x, u


def _guesses(sc, states: np.ndarray, nb: list[int], pinned=frozenset(), need=None):
    """Initial guesses of neighbours nb; with `need` (bools), only where true, NaN elsewhere
    (a neighbour whose data the agent carries over never reads its guess)."""
    m, K, model = len(nb), sc.K, sc.model
    gx, gu = np.full((m, K + 1, model.nx), np.nan), np.full((m, K, model.nu), np.nan)
    for c, j in enumerate(nb):
        if need is None or need[c]:
            gx[c], gu[c] = (fallback_rollout if j in pinned else rollout_guess)(model, states[j], K)
    return gx, gu


def build_agent(i: int, sc, admm: ADMMConfig, states: np.ndarray, nbrs: list[list[int]], hold: list[list[int]], goal: np.ndarray):
    """Agent i before the first step, as both runtimes build it (then `rebase_agent` at t=0)."""
    gx, gu = _guesses(sc, states, nbrs[i])
    return make_agent(i, sc.model, sc.K, sc.cost(goal), nbrs[i], hold[i], states[nbrs[i]], gx, gu, admm, x_bounds=sc.x_bounds)


def goal_guess(model, x0: np.ndarray, goal: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """The own plan's restart when the task logic hands out a new goal: the model's steering
    guess where it has one (Dubins), else the zero-input rollout (linear models need none)."""
    steer = getattr(model, "steer_guess", None)
    return steer(x0, goal, K) if steer is not None else rollout_guess(model, x0, K)


def rebase_agent(a, sc, t: int, states: np.ndarray, nb: list[int], hold: list[int], goal: np.ndarray, pinned=frozenset(), restart: bool = False) -> None:
    """The start of an MPC step for one agent: observed states, this step's neighbourhood, goal;
    `pinned` neighbours (agent gone) are held to their fallback rollout. A new goal (warehouse
    task), or `restart`, restarts the agent's own plan from `goal_guess` instead of the shifted
    old plan, which ends at rest at the old goal."""
    fresh = restart or (a.cost is not None and not np.array_equal(a.cost.goal, goal))
    gx, gu = _guesses(sc, states, nb, pinned, need=[not k for k in a.carried(nb, pinned, fresh)])
    if fresh:
        gx[0], gu[0] = goal_guess(sc.model, states[nb[0]], goal, sc.K)
    a.rebase(t, nb, hold, states[nb], gx, gu, sc.cost(goal), pinned=frozenset(pinned), fresh_own=fresh)


# ---- one control step, as both runtimes take it ------------------------------------------------


class StepTopology:
    """Who plans with whom in one control step, from the states every agent observes alike: the
    k nearest of each robot, the holders of each robot's copies, and (`active`: robots whose
    agents plan this step; None: all) the neighbours held to their fallback because nobody plans them."""

    def __init__(self, states: np.ndarray, pos_idx, k: int, active=None) -> None:
        self.states, self.active = states, None if active is None else frozenset(active)
        self.nbrs = neighbourhoods(states, pos_idx, k)
        self.holders = holders_of(self.nbrs, self.active)

    def pinned(self, i: int) -> frozenset[int]:
        return frozenset() if self.active is None else frozenset(j for j in self.nbrs[i][1:] if j not in self.active)


def begin_step(a, sc, it0: int, topo: StepTopology, goal: np.ndarray) -> None:
    """Agent `a` at the start of the control step whose first iteration is `it0`: re-based on
    the observed states, its neighbourhood and holders of this step, its goal."""
    i = a.id
    rebase_agent(a, sc, it0, topo.states, topo.nbrs[i], topo.holders[i], goal, topo.pinned(i))


def step_command(flt, a, states: np.ndarray):
    """The command of agent `a` at the end of its step's iterations: its plan's first input through
    the robot's safety filter (None: no filter), with whether its last solve succeeded.
    (command, ok, the filter's outcome)."""
    ok = bool(a.last_ok)
    u, out = safe_command(flt, a.id, states, a.plan()[1][0], ok)
    return u, ok, out
