"""Runs in one process: the agents, the paper's delay model on a virtual clock (deterministic for a
seed) and, for a receding horizon, a sim backend stepping the world.

`run_plan` runs a one-shot schedule (trajectory optimisation: N iterations, then the plans);
`run_mpc` a receding-horizon one (every control step: observe, re-choose the neighbourhoods,
re-base, run the step's iterations, apply the first inputs). The deployed runtime runs the same
agents and the same `sim.episode.Episode` over Zenoh.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from agent.central import solve_central
from agent.horizon import StepTopology, begin_step, build_agent, step_command
from agent.safety import make_filter
from bridge.delay import DelayModel
from sim.episode import Episode
from sim.scenarios.mpc import MPCScenario
from sim.scenarios.trajopt import TrajoptProblem
from swarm.run.build import build_agents, build_scenario, make_world, problem_of, world_summary
from swarm.run.engine import Engine
from swarm.run.metrics import evaluate_trajectories
from swarm.run.summary import Measured, median, one_shot_summary, p95, receding_summary
from swarm.run.spec import OneShot, RecedingHorizon

__all__ = ["MPCResult", "PlanResult", "makespan", "run_mpc", "run_plan"]


@dataclass
class PlanResult:
    summary: dict
    x: np.ndarray
    u: np.ndarray
    problem: TrajoptProblem
    engine: Engine | None = None


def makespan(x: np.ndarray, goals: np.ndarray, pos_idx: tuple[int, ...], dt: float, tol: float) -> float | None:
    """First time from which every agent stays within `tol` of its goal; None if never."""
    pos = np.array(pos_idx)
    err = np.linalg.norm(x[:, :, pos] - goals[:, None, pos], axis=-1).max(axis=0)  # (K+1,)
    inside = err <= tol
    if not inside[-1]:
        return None
    k = len(inside) - 1
    while k > 0 and inside[k - 1]:
        k -= 1
    return float(k * dt)


def run_plan(cfg: OneShot, on_iteration=None) -> PlanResult:
    """Run one planning problem with the configured method; returns summary and trajectories."""
    problem = problem_of(cfg)
    t0 = time.perf_counter()
    engine = None
    if cfg.method == "central":
        res = solve_central(problem.model, problem.K, problem.costs, problem.x0, problem.x_init, problem.u_init, cfg.admm.rhs, solver=cfg.admm.solver)
        x, u = res.x, res.u
        m = Measured([], [], [], [], 0 if res.ok else 1, _engine_messages(None), {}, primal_owner=[], disagreement=[], extra={"sqp_iterations": res.sqp_iterations})
    else:
        agents = build_agents(problem, cfg.admm)
        engine = Engine(agents, DelayModel(cfg.delay))
        engine.run(cfg.iterations, on_iteration)
        x = np.stack([a.plan()[0] for a in agents])
        u = np.stack([a.plan()[1] for a in agents])
        recs = engine.records
        solve_ms = [v for it in engine.stats for s in it for v in s.solve_ms]
        m = Measured([r.primal for r in recs], [r.dual for r in recs], [v for it in engine.stats for s in it for v in (s.stale_gl + s.stale_lg)], solve_ms,
                     int(sum(a.failures for a in agents)), _engine_messages(engine), {"solve_ms_median": median(solve_ms), "solve_ms_p95": p95(solve_ms)},
                     primal_owner=[r.primal_owner for r in recs], disagreement=[r.disagreement for r in recs])
    m.timings.update(wall_s=time.perf_counter() - t0, late_iterations=0, late_messages=0, skipped_iterations=0,
                     iterations_per_agent=[cfg.iterations] * problem.n if engine is not None else [])  # a virtual clock: nothing is late
    ev = evaluate_trajectories(x, u, problem.goals, problem.model.pos_idx, problem.r_min, problem.costs, cfg.goal_tol)
    if m.failures and cfg.method == "central":
        ev["success"] = False
    summary = one_shot_summary(cfg, problem, ev, m, makespan(x, problem.goals, problem.model.pos_idx, problem.model.dt, cfg.goal_tol))
    return PlanResult(summary, x, u, problem, engine)


def _engine_messages(engine: Engine | None) -> dict:
    """The messages section of an in-process run: the delay model routed everything; nothing was
    rejected or recorded (no network, no recording)."""
    if engine is None:
        return {"sent": 0, "received": 0, "dropped_by_proxy": 0, "delayed_by_proxy": 0, "forwarded_by_proxy": 0, "rejected": 0, "rejected_by_reason": {},
                "rejected_by_process": {}, "not_delivered": 0, "record": "none", "decisions": 0}
    return {"sent": engine.sent, "received": engine.delivered, "dropped_by_proxy": engine.dropped, "delayed_by_proxy": engine.delayed,
            "forwarded_by_proxy": engine.sent - engine.dropped, "rejected": 0, "rejected_by_reason": {}, "rejected_by_process": {},
            "not_delivered": engine.sent - engine.delivered - engine.dropped, "record": "none", "decisions": 0}


@dataclass
class MPCResult:
    summary: dict
    x: np.ndarray  # executed states (N, T+1, nx)
    u: np.ndarray  # applied inputs (N, T, nu)
    plans: np.ndarray  # own planned positions per step (T, N, K+1, pdim)
    goals: np.ndarray  # goals per step (T, N, nx)
    scenario: MPCScenario


def run_mpc(cfg: RecedingHorizon, on_step=None) -> MPCResult:
    """One receding-horizon run in this process: every control step observe, re-choose the
    neighbourhoods, re-base, run the step's ADMM iterations, apply the first inputs (the world
    is a `sim.episode.Episode`). `on_step(s, states, task)` after every step."""
    sc = build_scenario(cfg)
    admm = cfg.admm(sc)
    model, K, N = sc.model, sc.K, sc.n
    pos = list(model.pos_idx)
    ep = Episode(sc, make_world(cfg.backend, sc))
    states, task = ep.states, ep.task
    topo = StepTopology(states, pos, cfg.k_neighbours)
    agents = [build_agent(i, sc, admm, states, topo.nbrs, topo.holders, task.goals[i]) for i in range(N)]
    engine = Engine(agents, DelayModel(cfg.delay, record=False))
    flt = make_filter(cfg.safety, model, sc.r_min)
    plans = []
    step_ms, primal, dual, disagreement = [], [], [], []
    t = 0
    t_start = time.perf_counter()
    try:
        while not ep.over:
            states = ep.states
            topo = StepTopology(states, pos, cfg.k_neighbours)
            for a in agents:
                begin_step(a, sc, t, topo, task.goals[a.id])
            w0 = time.perf_counter()
            for _ in range(cfg.iters_per_step):
                rec = engine.step(t)
                t += 1
            step_ms.append(1e3 * (time.perf_counter() - w0))
            primal.append(rec.primal)
            dual.append(rec.dual)
            disagreement.append(rec.disagreement)
            plans.append(np.stack([a.plan()[0][:, pos] for a in agents]))
            ep.apply([step_command(flt, a, states) for a in agents])
            if on_step is not None:
                on_step(ep.step - 1, ep.states, task)
    finally:
        ep.shutdown()
    wall = time.perf_counter() - t_start
    stale = [v for it in engine.stats for st in it for v in (st.stale_gl + st.stale_lg)]
    solve_ms = [v for it in engine.stats for st in it for v in st.solve_ms]
    timings = {"wall_s": wall, "mpc_step_ms_mean": float(np.mean(step_ms)) if step_ms else None, "mpc_step_ms_median": median(step_ms), "mpc_step_ms_p95": p95(step_ms),
               "mpc_step_ms": step_ms, "realtime": False, "solve_ms_median": median(solve_ms), "solve_ms_p95": p95(solve_ms), "late_iterations": 0, "late_messages": 0,
               "iterations_done": {str(a.id): t for a in agents}}
    m = Measured(primal, dual, stale, solve_ms, int(sum(a.failures for a in agents)), _engine_messages(engine), timings, disagreement=disagreement)
    summary = receding_summary(cfg, world_summary(cfg, ep), m)
    x, u, goals = ep.trajectories()
    return MPCResult(summary, x, u, np.stack(plans) if plans else np.zeros((0, N, K + 1, len(pos))), goals, sc)
