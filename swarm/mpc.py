"""Receding-horizon runs in one process: agents, the paper's delay model and a sim backend.

Every control step: observe, re-choose each robot's k nearest neighbours, re-base every
agent (warm start from its shifted plan), run `admm_iters` ADMM iterations (global
iteration counter, so delays and staleness carry across steps), apply the first input of
each own plan (or the fallback if the robot's last local solve failed), step the sim,
run the scenario's task logic. The multi-process sim runs the same steps over Zenoh.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from agent.admm import ADMMConfig, make_agent
from agent.local_qp import OsqpSettings, SolverConfig
from bridge.delay import DelayConfig, DelayModel
from sim.backend import KinematicBackend
from sim.scenarios.mpc import MPCScenario, make_scenario
from sim.scenarios.trajopt import nearest_neighbourhoods
from swarm.engine import Engine
from swarm.errors import ConfigError
from swarm.metrics import staleness_stats
from swarm.plan import to_jsonable

__all__ = ["MPCConfig", "MPCResult", "run_mpc", "neighbourhoods", "holders_of", "rollout_guess", "build_agent", "rebase_agent", "fallback_rollout", "separation", "make_backend", "BACKENDS"]

BACKENDS = ("pybullet", "kinematic")


@dataclass(frozen=True)
class MPCConfig:
    scenario: str = "circle"
    n_agents: int | None = None
    method: str = "da"
    delay: DelayConfig = field(default_factory=DelayConfig)
    admm_iters: int = 10
    sqp_steps: int = 1
    k_neighbours: int = 3
    global_update: str = "full"
    rho_x: float = 0.1
    rho_u: float = 0.001
    backend: str = "pybullet"
    time_limit: float | None = None
    margin: float | None = None  # collision margin over r_min; None: the scenario's
    # exact-L1 weight of the soft collision rows: a local MPC problem is never infeasible
    # because stale copies' plans collide; the sim's separation check stays the judge
    soft_collisions: float | None = 1000.0  # docs/sweeps/mpc_soft_weight.md
    # solver shared by every method in MPC: PIQP (docs/sweeps/solver.md: the Dubins local
    # solve's mean 0.24x and p95 0.06x OSQP's; drones 0.88x and 0.27x). With --solver osqp:
    # Ruiz scaling on (the drone QP is badly scaled: jerk and force inputs), an iteration cap
    # that bounds a control step (a capped solve counts as a failure: fallback), warm start
    # from the shifted plan at each step
    solver: SolverConfig = field(default_factory=lambda: SolverConfig("piqp", osqp=OsqpSettings(scaling=10, max_iter=4000)))
    warm_shift: bool = True

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError("backend", self.backend, f"one of {', '.join(BACKENDS)}")
        if self.admm_iters < 1:
            raise ConfigError("admm_iters", self.admm_iters, ">= 1")
        if self.k_neighbours < 1:
            raise ConfigError("k_neighbours", self.k_neighbours, ">= 1")
        if self.method == "central":
            raise ConfigError("method", self.method, "a distributed method (da, lb, fp, rb, fc) for MPC")

    def admm(self, sc: MPCScenario) -> ADMMConfig:
        return ADMMConfig(
            method=self.method, rho_x=self.rho_x, rho_u=self.rho_u, d_max=self.delay.d_max, sqp_steps=self.sqp_steps,
            global_update=self.global_update, r_min=sc.r_min, margin=sc.margin, soft_collisions=self.soft_collisions,
            solver=self.solver, warm_shift=self.warm_shift,
        )

    @property
    def iters_per_step(self) -> int:
        return 1 if self.method == "fc" else self.admm_iters  # FC-Opt plans once per step


@dataclass
class MPCResult:
    summary: dict
    x: np.ndarray  # executed states (N, T+1, nx)
    u: np.ndarray  # applied inputs (N, T, nu)
    plans: np.ndarray  # own planned positions per step (T, N, K+1, pdim)
    goals: np.ndarray  # goals per step (T, N, nx)
    scenario: MPCScenario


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


def rollout_guess(model, x0: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """A neighbour's trajectory when nothing better is known: zero input from its state."""
    u = np.zeros((K, model.nu))
    x = np.empty((K + 1, model.nx))
    x[0] = x0
    for k in range(K):
        x[k + 1] = model.step(x[k], u[k])
    return x, u


def _guesses(sc: MPCScenario, states: np.ndarray, nb: list[int], pinned=frozenset(), need=None):
    """Initial guesses of neighbours nb; with `need` (bools), only where true, NaN elsewhere
    (a neighbour whose data the agent carries over never reads its guess)."""
    m, K, model = len(nb), sc.K, sc.model
    gx, gu = np.full((m, K + 1, model.nx), np.nan), np.full((m, K, model.nu), np.nan)
    for c, j in enumerate(nb):
        if need is None or need[c]:
            gx[c], gu[c] = (fallback_rollout if j in pinned else rollout_guess)(model, states[j], K)
    return gx, gu


def build_agent(i: int, sc: MPCScenario, admm: ADMMConfig, states: np.ndarray, nbrs: list[list[int]], hold: list[list[int]], goal: np.ndarray):
    """Agent i before the first step, as both runtimes build it (then `rebase_agent` at t=0)."""
    gx, gu = _guesses(sc, states, nbrs[i])
    return make_agent(i, sc.model, sc.K, sc.cost(goal), nbrs[i], hold[i], states[nbrs[i]], gx, gu, admm, x_bounds=sc.x_bounds)


def goal_guess(model, x0: np.ndarray, goal: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """The own plan's restart when the task logic hands out a new goal: the model's steering
    guess where it has one (Dubins), else the zero-input rollout (linear models need none)."""
    steer = getattr(model, "steer_guess", None)
    return steer(x0, goal, K) if steer is not None else rollout_guess(model, x0, K)


def rebase_agent(a, sc: MPCScenario, t: int, states: np.ndarray, nb: list[int], hold: list[int], goal: np.ndarray, pinned=frozenset(), restart: bool = False) -> None:
    """The start of an MPC step for one agent: observed states, this step's neighbourhood, goal;
    `pinned` neighbours (agent gone) are held to their fallback rollout. A new goal (warehouse
    task), or `restart`, restarts the agent's own plan from `goal_guess` instead of the shifted
    old plan, which ends at rest at the old goal."""
    fresh = restart or (a.cost is not None and not np.array_equal(a.cost.goal, goal))
    gx, gu = _guesses(sc, states, nb, pinned, need=[not k for k in a.carried(nb, pinned, fresh)])
    if fresh:
        gx[0], gu[0] = goal_guess(sc.model, states[nb[0]], goal, sc.K)
    a.rebase(t, nb, hold, states[nb], gx, gu, sc.cost(goal), pinned=frozenset(pinned), fresh_own=fresh)


def separation(states: np.ndarray, pos, r_min: float) -> tuple[float, set[tuple[int, int]]]:
    """Smallest centre distance and the pairs closer than r_min (a collision either way)."""
    n = len(states)
    pos = list(pos)
    d = np.linalg.norm(states[:, None, pos] - states[None, :, pos], axis=-1)
    d[np.arange(n), np.arange(n)] = np.inf
    return float(d.min()), {(int(a), int(b)) for a, b in zip(*np.nonzero(d < r_min)) if a < b}


def make_backend(backend: str, sc: MPCScenario, gui: bool = False):
    if backend == "pybullet":
        from sim.world import PyBulletWorld

        return PyBulletWorld(sc, gui=gui)
    b = KinematicBackend(sc.model, sc.model.dt)
    b.reset(sc.x0)
    return b


def _make_backend(cfg: MPCConfig, sc: MPCScenario):
    return make_backend(cfg.backend, sc)


def run_mpc(cfg: MPCConfig, seed: int | None = None, on_step=None) -> MPCResult:
    seed = cfg.delay.seed if seed is None else seed
    sc = make_scenario(cfg.scenario, cfg.n_agents, seed)
    if cfg.time_limit is not None:
        sc.time_limit = cfg.time_limit
    if cfg.margin is not None:
        sc.margin = cfg.margin
    admm = cfg.admm(sc)
    model, K, N = sc.model, sc.K, sc.n
    pos = list(model.pos_idx)
    sim = _make_backend(cfg, sc)
    task = sc.task_logic()
    states = sim.states()
    nbrs = neighbourhoods(states, pos, cfg.k_neighbours)
    hold = holders_of(nbrs)
    agents = [build_agent(i, sc, admm, states, nbrs, hold, task.goals[i]) for i in range(N)]
    engine = Engine(agents, DelayModel(cfg.delay, record=False))
    xs, us, plans, goals = [states.copy()], [], [], []
    step_ms, primal, dual, disagreement = [], [], [], []
    fallbacks = 0
    collisions: set[tuple[int, int]] = set()
    contacts_total = 0
    min_sep = np.inf
    t = 0
    steps = int(np.ceil(sc.time_limit / model.dt - 1e-9))
    t_start = time.perf_counter()
    try:
        for s in range(steps):
            nbrs = neighbourhoods(states, pos, cfg.k_neighbours)
            hold = holders_of(nbrs)
            for i, a in enumerate(agents):
                rebase_agent(a, sc, t, states, nbrs[i], hold[i], task.goals[i])
            w0 = time.perf_counter()
            for _ in range(cfg.iters_per_step):
                rec = engine.step(t)
                t += 1
            step_ms.append(1e3 * (time.perf_counter() - w0))
            primal.append(rec.primal)
            dual.append(rec.dual)
            disagreement.append(rec.disagreement)
            u = np.empty((N, model.nu))
            for i, a in enumerate(agents):
                if a.last_ok:  # the QP meets the input box to solver tolerance: clip what is sent
                    u[i] = np.clip(a.plan()[1][0], model.u_min, model.u_max)
                else:
                    u[i] = model.fallback(states[i])
                    fallbacks += 1
            plans.append(np.stack([a.plan()[0][:, pos] for a in agents]))
            goals.append(task.goals.copy())
            sim.step(u)
            states = sim.states()
            us.append(u)
            xs.append(states.copy())
            # a collision: bodies touching, or centres closer than r_min
            d_min, close = separation(states, pos, sc.r_min)
            min_sep = min(min_sep, d_min)
            touch = sim.contacts()
            contacts_total += len(touch)
            collisions |= close | touch
            task.update(states, sim.time)
            if hasattr(sim, "show_goals"):
                sim.show_goals(task.goals)
            if on_step is not None:
                on_step(s, states, task)
            if task.done or collisions:
                break
    finally:
        sim.shutdown()
    wall = time.perf_counter() - t_start
    stale = [v for it in engine.stats for st in it for v in (st.stale_gl + st.stale_lg)]
    solve_ms = [v for it in engine.stats for st in it for v in st.solve_ms]
    tm = task.metrics()
    success = bool(task.done and not collisions and tm.get("deadlocks", 0) == 0)
    x = np.stack(xs, axis=1)
    summary = {
        "method": cfg.method,
        "seed": seed,
        "scenario": sc.name,
        "config": to_jsonable({"mpc": cfg, "admm": admm, "scenario": {"n": N, "K": K, "dt": model.dt, "r_min": sc.r_min, "margin": sc.margin, "time_limit": sc.time_limit, "goal_tol": sc.goal_tol, "k_neighbours": cfg.k_neighbours, "q": sc.q, "r": sc.r, "qf": sc.qf, "geometry": sc.geometry, "model": model.name}}),
        "success": success,
        "collisions": len(collisions),
        "collision_pairs": sorted(collisions),
        "contacts": contacts_total,
        "min_separation": min_sep,
        "makespan_s": task.makespan,
        "sim_time_s": float(sim.time),
        "goal_errors": np.linalg.norm(states[:, pos] - task.goals[:, pos], axis=1).tolist(),
        "cost": float(sum(sc.cost(task.goals[i]).value(x[i], np.stack(us, 1)[i]) for i in range(N))) if us else None,
        "primal_residual": primal,
        "dual_residual": dual,
        "disagreement": disagreement,
        "mean_primal_residual": float(np.mean(primal)) if primal else None,
        "mean_dual_residual": float(np.mean(dual)) if dual else None,
        "fallbacks": fallbacks,
        "solver_failures": int(sum(a.failures for a in agents)),
        "staleness": staleness_stats(stale),
        "messages": {"sent": engine.sent, "received": engine.delivered, "dropped_by_proxy": engine.dropped, "rejected": 0, "recorded": 0},
        "timings": {
            "wall_s": wall,
            "mpc_step_ms_mean": float(np.mean(step_ms)) if step_ms else None,
            "mpc_step_ms": step_ms,
            "mpc_step_ms_p95": float(np.percentile(step_ms, 95)) if step_ms else None,
            "solve_ms_median": float(np.median(solve_ms)) if solve_ms else None,
        },
        **tm,
    }
    return MPCResult(to_jsonable(summary), x, np.stack(us, 1) if us else np.zeros((N, 0, model.nu)), np.stack(plans) if plans else np.zeros((0, N, K + 1, len(pos))), np.stack(goals) if goals else np.zeros((0, N, model.nx)), sc)


