"""What a run is built from: its scenario (the one place that applies a spec's overrides) and its
agents. Both runtimes, and every summary, build through here, so they plan and judge the same."""

from __future__ import annotations

from agent.admm import ADMMConfig, make_agent
from sim.backend import KinematicBackend, SimBackend
from sim.scenarios.mpc import MPCScenario, make_scenario
from sim.scenarios.trajopt import TrajoptProblem, circle_swap
from swarm.core.config import to_jsonable
from swarm.run.spec import OneShot, RecedingHorizon

__all__ = ["build_agents", "build_one", "build_scenario", "config_record", "make_world", "model_view", "problem_of", "world_summary"]


def problem_of(spec: OneShot) -> TrajoptProblem:
    """The trajectory-optimisation problem of a one-shot run."""
    return circle_swap(spec.scenario, seed=spec.seed)


def build_agents(problem: TrajoptProblem, cfg: ADMMConfig) -> list:
    holders = problem.holders()
    agents = []
    for i in range(problem.n):
        nb = problem.neighbours[i]
        agents.append(
            make_agent(i, problem.model, problem.K, problem.costs[i], nb, holders[i], problem.x0[nb], problem.x_init[nb], problem.u_init[nb], cfg)
        )
    return agents


def build_one(problem: TrajoptProblem, cfg: ADMMConfig, i: int):
    """Agent i exactly as `build_agents` builds it (a deployed agent process builds only its own)."""
    holders = problem.holders()
    nb = problem.neighbours[i]
    return make_agent(i, problem.model, problem.K, problem.costs[i], nb, holders[i], problem.x0[nb], problem.x_init[nb], problem.u_init[nb], cfg)


def build_scenario(cfg: RecedingHorizon, n: int | None = None) -> MPCScenario:
    """The scenario of a run, with the config's overrides (robots, time limit, margin, cost scale): every
    runtime and every summary builds it here, so they plan and judge the same world."""
    sc = make_scenario(cfg.scenario, n if n is not None else cfg.n_agents, cfg.delay.seed)
    if cfg.time_limit is not None:
        sc.time_limit = cfg.time_limit
    if cfg.margin is not None:
        sc.margin = cfg.margin
    if cfg.cost_scale != 1.0:
        sc.q, sc.r, sc.qf = sc.q * cfg.cost_scale, sc.r * cfg.cost_scale, sc.qf * cfg.cost_scale
    return sc


def model_view(m) -> dict:
    """How a robot of model `m` is shown (its DynamicsModel metadata), as configs record it."""
    return {"name": m.name, "pos_idx": list(m.pos_idx), "heading_idx": m.heading_idx,
            "vel_idx": list(m.vel_idx) if m.vel_idx is not None else None, "shape": m.shape}


def config_record(cfg: RecedingHorizon, sc: MPCScenario) -> dict:
    """summary.json's `config` of an MPC run: every parameter, the scenario's geometry included."""
    model = sc.model
    return to_jsonable({"mpc": cfg, "admm": cfg.admm(sc), "scenario": {
        "n": sc.n, "K": sc.K, "dt": model.dt, "r_min": sc.r_min, "margin": sc.margin, "time_limit": sc.time_limit, "goal_tol": sc.goal_tol,
        "k_neighbours": cfg.k_neighbours, "q": sc.q, "r": sc.r, "qf": sc.qf, "geometry": sc.geometry, "model": model.name,
        "view": model_view(model)}})


def world_summary(cfg: RecedingHorizon, ep) -> dict:
    """The world's part of an MPC run's summary (the sim process's `sim_final` metrics, the
    in-process runner's alike): the run's names and config, and the episode's verdict."""
    return to_jsonable({"method": cfg.method, "seed": cfg.delay.seed, "scenario": ep.sc.name, "config": config_record(cfg, ep.sc), **ep.judge()})


def make_world(backend: str, sc: MPCScenario, gui: bool = False) -> SimBackend:
    """The world a receding-horizon run is stepped in: PyBullet, or the kinematic integrator."""
    if backend == "pybullet":
        from sim.world import PyBulletWorld  # here, not above: pybullet loads a large library and prints a banner

        return PyBulletWorld(sc, gui=gui)
    b = KinematicBackend(sc.model, sc.model.dt)
    b.reset(sc.x0)
    return b
