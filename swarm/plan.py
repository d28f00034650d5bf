"""One trajectory-optimisation run in the in-process engine: build agents, run, summarise, write.

Used by `swarm plan`, the experiments and the tests; the multi-process runtime builds
its agents with the same `build_agents`, so both runtimes start from identical data.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path

import numpy as np

from agent.admm import ADMMConfig, make_agent
from agent.central import solve_central
from bridge.delay import DelayConfig, DelayModel
from sim.scenarios.trajopt import CircleSwapConfig, TrajoptProblem, circle_swap
from swarm.engine import Engine
from swarm.errors import ConfigError
from swarm.metrics import evaluate_trajectories, staleness_stats

__all__ = ["PlanConfig", "PlanResult", "build_agents", "run_plan", "write_outputs", "makespan", "to_jsonable"]


@dataclass(frozen=True)
class PlanConfig:
    scenario: CircleSwapConfig = field(default_factory=CircleSwapConfig)
    admm: ADMMConfig = field(default_factory=ADMMConfig)
    delay: DelayConfig = field(default_factory=DelayConfig)
    iterations: int = 30
    goal_tol: float = 0.1

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ConfigError("iterations", self.iterations, ">= 1")
        if self.delay.max_delay >= self.scenario.K:
            raise ConfigError("max_delay", self.delay.max_delay, f"< K={self.scenario.K} (the paper's d_max < K)")
        if self.admm.d_max != self.delay.d_max:
            raise ConfigError("admm.d_max", self.admm.d_max, f"equal to the delay model's bound {self.delay.d_max}")
        if self.admm.r_min != self.scenario.r_min:
            raise ConfigError("admm.r_min", self.admm.r_min, f"equal to the scenario's r_min {self.scenario.r_min}")

    @property
    def seed(self) -> int:
        return self.delay.seed


@dataclass
class PlanResult:
    summary: dict
    x: np.ndarray
    u: np.ndarray
    problem: TrajoptProblem
    engine: Engine | None = None


def build_agents(problem: TrajoptProblem, cfg: ADMMConfig) -> list:
    holders = problem.holders()
    agents = []
    for i in range(problem.n):
        nb = problem.neighbours[i]
        agents.append(
            make_agent(i, problem.model, problem.K, problem.costs[i], nb, holders[i], problem.x0[nb], problem.x_init[nb], problem.u_init[nb], cfg)
        )
    return agents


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


def to_jsonable(obj):
    if is_dataclass(obj):
        return {k: to_jsonable(v) for k, v in asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    return obj


def run_plan(cfg: PlanConfig, on_iteration=None) -> PlanResult:
    """Run one planning problem with the configured method; returns summary and trajectories."""
    problem = circle_swap(cfg.scenario, seed=cfg.seed)
    t0 = time.perf_counter()
    engine = None
    if cfg.admm.method == "central":
        res = solve_central(problem.model, problem.K, problem.costs, problem.x0, problem.x_init, problem.u_init, cfg.admm.rhs, solver=cfg.admm.solver)
        x, u = res.x, res.u
        primal, dual, primal_owner, disagreement, stale = [], [], [], [], []
        failures = 0 if res.ok else 1
        messages = {"sent": 0, "received": 0, "dropped_by_proxy": 0, "rejected": 0, "recorded": 0}
        solve_ms: list[float] = []
        extra = {"sqp_iterations": res.sqp_iterations}
    else:
        agents = build_agents(problem, cfg.admm)
        engine = Engine(agents, DelayModel(cfg.delay))
        engine.run(cfg.iterations, on_iteration)
        x = np.stack([a.plan()[0] for a in agents])
        u = np.stack([a.plan()[1] for a in agents])
        recs = engine.records
        primal = [r.primal for r in recs]
        dual = [r.dual for r in recs]
        primal_owner = [r.primal_owner for r in recs]
        disagreement = [r.disagreement for r in recs]
        stale = [v for it in engine.stats for s in it for v in (s.stale_gl + s.stale_lg)]
        failures = int(sum(a.failures for a in agents))
        messages = {"sent": engine.sent, "received": engine.delivered, "dropped_by_proxy": engine.dropped, "rejected": 0, "recorded": 0}
        solve_ms = [v for it in engine.stats for s in it for v in s.solve_ms]
        extra = {}
    wall = time.perf_counter() - t0
    ev = evaluate_trajectories(x, u, problem.goals, problem.model.pos_idx, problem.r_min, problem.costs, cfg.goal_tol)
    if failures and cfg.admm.method == "central":
        ev["success"] = False
    summary = {
        "method": cfg.admm.method,
        "seed": cfg.seed,
        "scenario": problem.name,
        "config": to_jsonable({"scenario": cfg.scenario, "admm": cfg.admm, "delay": cfg.delay, "iterations": cfg.iterations, "goal_tol": cfg.goal_tol, "geometry": problem.geometry}),
        **ev,
        "makespan_s": makespan(x, problem.goals, problem.model.pos_idx, problem.model.dt, cfg.goal_tol),
        "primal_residual": primal,
        "dual_residual": dual,
        "primal_residual_owner": primal_owner,
        "disagreement": disagreement,
        "staleness": staleness_stats(stale),
        "messages": messages,
        "solver_failures": failures,
        "timings": {
            "wall_s": wall,
            "solve_ms_median": float(np.median(solve_ms)) if solve_ms else None,
            "solve_ms_p95": float(np.percentile(solve_ms, 95)) if solve_ms else None,
        },
        **extra,
    }
    return PlanResult(to_jsonable(summary), x, u, problem, engine)


def write_outputs(out: Path, result: PlanResult) -> tuple[Path, Path]:
    """summary.json and trajectories.npz in the format of DESIGN §7."""
    out.mkdir(parents=True, exist_ok=True)
    sp = out / "summary.json"
    sp.write_text(json.dumps(result.summary, indent=2))
    tp = out / "trajectories.npz"
    m = result.problem.model
    np.savez(
        tp,
        x=result.x,
        u=result.u,
        dt=m.dt,
        r_min=result.problem.r_min,
        u_max=m.u_max,
        model=m.name,
        goals=result.problem.goals,
    )
    return sp, tp
