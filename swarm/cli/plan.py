"""`swarm plan`: one run in this process: the circle swap's trajectory optimisation, or one
receding-horizon MPC run (circle, warehouse, drones) with or without the safety filter."""

from __future__ import annotations

from pathlib import Path

import typer

from swarm.cli.params import (
    METHOD_HELP,
    SOLVER_HELP,
    PANEL_METHOD,
    PANEL_NETWORK,
    PANEL_OUTPUT,
    PANEL_SCENARIO,
    Backend,
    GlobalUpdate,
    Method,
    Safety,
    Scenario,
    Solver,
    plain,
)
from swarm.cli.fields import mpc_outcome, safety_field, status
from swarm.core.errors import ConfigError
from swarm.core.limits import MAX_ADMM_ITERS, MAX_AGENTS, MAX_HORIZON, MAX_ITERATIONS, MAX_SIM_S, MAX_SQP_STEPS, SEED_MAX, SEED_WHY, check_int, check_number
from swarm.core import registry

__all__ = ["METHOD_HELP", "SOLVER_HELP", "plan", "register"]

# The domain and numpy load in the two functions that run a plan (not at the top): `swarm plan
# --help` and an option refused at the edge load neither (swarm/cli/__init__.py).



def plan(
    scenario: Scenario = typer.Option("trajopt", "--scenario", "-s", case_sensitive=False, rich_help_panel=PANEL_SCENARIO, help="trajopt (default: the circle swap planned once, trajectory optimisation) or circle, warehouse, drones, an installed scenario plug-in: one receding-horizon MPC run in this process (no processes, no network: the proxy's delays are drawn in-process)."),
    agents: int | None = typer.Option(None, "--agents", "-n", rich_help_panel=PANEL_SCENARIO, help="Number of robots (>= 2); default: the scenario's (8, drones 10)."),
    neighbourhood: int | None = typer.Option(None, "--neighbourhood", rich_help_panel=PANEL_SCENARIO, help="trajopt: k nearest agents (self included) instead of all agents."),
    margin: float | None = typer.Option(None, "--margin", rich_help_panel=PANEL_SCENARIO, help="Collision margin over r_min in metres (>= 0); default: the shared configuration."),
    time_limit: float | None = typer.Option(None, "--time-limit", rich_help_panel=PANEL_SCENARIO, help="MPC: sim seconds before the run ends (> 0; default: the scenario's)."),
    backend: Backend = typer.Option(Backend.pybullet, "--backend", case_sensitive=False, rich_help_panel=PANEL_SCENARIO, help="MPC sim backend: PyBullet physics, or the robots' own models integrated (no physics, fast)."),
    method: Method = typer.Option("da", "--method", "-m", case_sensitive=False, rich_help_panel=PANEL_METHOD, help=METHOD_HELP),
    iterations: int | None = typer.Option(None, "--iterations", rich_help_panel=PANEL_METHOD, help="trajopt: ADMM iterations (>= 1, default 30)."),
    admm_iters: int | None = typer.Option(None, "--admm-iters", rich_help_panel=PANEL_METHOD, help="MPC: ADMM iterations per control step (>= 1, default 10)."),
    k_neighbours: int | None = typer.Option(None, "--k-neighbours", rich_help_panel=PANEL_METHOD, help="MPC: neighbours per robot, re-chosen every step (>= 1, default 3)."),
    sqp_steps: int | None = typer.Option(None, "--sqp-steps", rich_help_panel=PANEL_METHOD, help="Re-linearisations of the collision constraints per iteration (>= 1; default trajopt 5, MPC 1)."),
    global_update: GlobalUpdate = typer.Option(GlobalUpdate.full, "--global-update", case_sensitive=False, rich_help_panel=PANEL_METHOD, help="full = sum(y + rho x)/sum(rho), avg = the paper's weighted average."),
    solver: Solver | None = typer.Option(None, "--solver", case_sensitive=False, rich_help_panel=PANEL_METHOD, help=SOLVER_HELP),
    safety: Safety | None = typer.Option(None, "--safety", case_sensitive=False, rich_help_panel=PANEL_METHOD, help="MPC: the safety filter between each robot's plan and its motors, on (default, as in swarm up) or off (the paper's methods as they are; docs/safety.md)."),
    delay_prob: float = typer.Option(0.0, "--delay-prob", rich_help_panel=PANEL_NETWORK, help="Probability in [0, 1] that a message is delayed, per link, round and iteration."),
    max_delay: int = typer.Option(2, "--max-delay", rich_help_panel=PANEL_NETWORK, help="Largest delay in iterations (1 <= d_max < K); delays are uniform on 1..d_max."),
    drop_prob: float = typer.Option(0.0, "--drop-prob", rich_help_panel=PANEL_NETWORK, help="Probability in [0, 1] that a message is lost (beyond the paper)."),
    seed: int = typer.Option(0, "--seed", rich_help_panel=PANEL_NETWORK, help="Seed (>= 0) of the delay realisation and the start jitter."),
    out: Path = typer.Option(None, "--out", "-o", rich_help_panel=PANEL_OUTPUT, help="Output folder for summary.json and trajectories.npz (default recordings/plan-<method>-<seed>, MPC plan-<scenario>-<method>-<seed>)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", rich_help_panel=PANEL_OUTPUT, help="Print only the output paths."),
) -> int:
    """Plan in this process: the circle swap once (trajectory optimisation), or one MPC run (--scenario circle|warehouse|drones)."""
    method, global_update, solver, scenario, backend, safety = map(plain, (method, global_update, solver, scenario, backend, safety))

    registry.check()  # a broken plug-in installed: one line naming it
    check_number("--delay-prob", delay_prob, 0.0, 1.0)
    check_number("--drop-prob", drop_prob, 0.0, 1.0)
    check_int("--seed", seed, 0, SEED_MAX, SEED_WHY)
    check_int("--max-delay", max_delay, 0, MAX_HORIZON - 1)  # and < the scenario's K, below
    counts = (("--agents", agents, 2, MAX_AGENTS), ("--neighbourhood", neighbourhood, 1, MAX_AGENTS), ("--iterations", iterations, 1, MAX_ITERATIONS),
              ("--admm-iters", admm_iters, 1, MAX_ADMM_ITERS), ("--k-neighbours", k_neighbours, 1, MAX_AGENTS), ("--sqp-steps", sqp_steps, 1, MAX_SQP_STEPS))
    for name, value, lo, hi in counts:
        if value is not None:
            check_int(name, value, lo, hi)
    if margin is not None:
        check_number("--margin", margin, 0.0, unit="m")
    if time_limit is not None:
        check_number("--time-limit", time_limit, 0.0, MAX_SIM_S, lo_open=True, unit="s")
    if global_update not in ("full", "avg"):
        raise ConfigError("--global-update", global_update, "one of full, avg")
    if scenario == "trajopt":
        for name, value, instead in (("--time-limit", time_limit, ""), ("--admm-iters", admm_iters, " (trajopt: --iterations)"), ("--k-neighbours", k_neighbours, " (trajopt: --neighbourhood)"), ("--safety", safety, "")):
            if value is not None:
                raise ConfigError(name, value, f"only with an MPC --scenario (circle, warehouse, drones){instead}")
        return _plan_trajopt(agents or 8, neighbourhood, margin, method, 30 if iterations is None else iterations, 5 if sqp_steps is None else sqp_steps, global_update, solver, delay_prob, max_delay, drop_prob, seed, out, quiet)
    else:
        for name, value, instead in (("--iterations", iterations, " (MPC: --admm-iters per step)"), ("--neighbourhood", neighbourhood, " (MPC: --k-neighbours)")):
            if value is not None:
                raise ConfigError(name, value, f"only with --scenario trajopt{instead}")
        return _plan_mpc(scenario, agents, margin, time_limit, backend, method, admm_iters, k_neighbours, sqp_steps, global_update, solver, safety or "on", delay_prob, max_delay, drop_prob, seed, out, quiet)


def _plan_trajopt(agents, neighbourhood, margin, method, iterations, sqp_steps, global_update, solver, delay_prob, max_delay, drop_prob, seed, out, quiet) -> int:

    from agent.admm import ADMMConfig
    from agent.qp_solvers import with_backend
    from bridge.delay import DelayConfig
    from sim.scenarios.trajopt import CircleSwapConfig
    from swarm.core.lifecycle import EXIT_OK, EXIT_PLAN_FAILED
    from swarm.run.inproc import run_plan
    from swarm.run.outputs import write_outputs
    from swarm.run.shared import SHARED
    from swarm.run.spec import OneShot

    K = SHARED.scenario.K
    lo = 1 if delay_prob > 0 else 0
    if not lo <= max_delay < K:
        raise ConfigError("--max-delay", max_delay, f"{lo} <= max_delay < K={K} (the planning horizon in knots)")
    if neighbourhood is not None and neighbourhood > agents:
        raise ConfigError("--neighbourhood", neighbourhood, f"1..{agents} (--agents, self included)")
    delay = DelayConfig(delay_prob, max_delay, drop_prob, seed)
    sc = CircleSwapConfig(**{**SHARED.scenario_kwargs(), "n_agents": agents, "neighbourhood": neighbourhood})
    admm = ADMMConfig(
        **{
            **SHARED.admm_kwargs(),
            "method": method,
            "d_max": delay.d_max,
            "sqp_steps": sqp_steps,
            "global_update": global_update,
            "r_min": sc.r_min,
            "solver": with_backend(SHARED.admm.solver, solver, "--solver"),
            **({"margin": margin} if margin is not None else {}),
        }
    )
    result = run_plan(OneShot(scenario=sc, admm=admm, delay=delay, iterations=iterations))
    out = out or Path("recordings") / f"plan-{method}-{seed}"
    sp, tp = write_outputs(out, result)
    s = result.summary
    if not quiet:
        pr = s["primal_residual"][-1] if s["primal_residual"] else float("nan")
        typer.echo(
            f"{status(s)}: {method} N={agents} P_delay={delay_prob} d_max={max_delay} seed={seed} solver={admm.solver.backend}  "
            f"cost={s['cost']:.3f}  min_sep={s['min_separation']:.3f} (r_min={sc.r_min})  collisions={s['collisions']}  "
            f"max_goal_err={max(s['goal_errors']):.3f}  final_primal={pr:.3g}  wall={s['timings']['wall_s']:.1f}s"
        )
    typer.echo(f"wrote {sp}\nwrote {tp}")
    return EXIT_OK if s["success"] else EXIT_PLAN_FAILED


def _plan_mpc(scenario, agents, margin, time_limit, backend, method, admm_iters, k_neighbours, sqp_steps, global_update, solver, safety, delay_prob, max_delay, drop_prob, seed, out, quiet) -> int:
    """One receding-horizon run in this process (swarm.run.inproc.run_mpc): the same planning,
    filter and judge as `swarm up`, without processes or sockets."""
    from agent.qp_solvers import with_backend
    from agent.safety import SafetyConfig
    from bridge.delay import DelayConfig
    from sim.scenarios.mpc import default_agents, make_scenario
    from swarm.core.lifecycle import EXIT_OK, EXIT_PLAN_FAILED
    from swarm.run.inproc import run_mpc
    from swarm.run.outputs import write_outputs
    from swarm.run.spec import RecedingHorizon
    from dataclasses import replace


    if method == "central":
        raise ConfigError("--method", method, "a distributed method in MPC (central is trajopt's reference)")
    n = default_agents(scenario) if agents is None else agents
    K = make_scenario(scenario, n, seed).K
    lo = 1 if delay_prob > 0 else 0
    if not lo <= max_delay < K:
        raise ConfigError("--max-delay", max_delay, f"{lo} <= max_delay < K={K} (the planning horizon in knots)")
    cfg = RecedingHorizon(scenario=scenario, n_agents=n, method=method, delay=DelayConfig(delay_prob, max_delay, drop_prob, seed), backend=backend, time_limit=time_limit,
                          margin=margin, global_update=global_update, safety=SafetyConfig.of(safety),
                          **{k: v for k, v in (("admm_iters", admm_iters), ("k_neighbours", k_neighbours), ("sqp_steps", sqp_steps)) if v is not None})
    cfg = replace(cfg, solver=with_backend(cfg.solver, solver, "--solver"))
    result = run_mpc(cfg)
    out = out or Path("recordings") / f"plan-{scenario}-{method}-{seed}"
    sp, tp = write_outputs(out, result)
    s = result.summary
    if not quiet:
        typer.echo(
            f"{status(s)}: {scenario} {method} N={n} P_delay={delay_prob} d_max={max_delay} seed={seed} in-process solver={cfg.solver.backend}  "
            f"{mpc_outcome(s)}{safety_field(s)}wall={s['timings']['wall_s']:.1f}s"
        )
    typer.echo(f"wrote {sp}\nwrote {tp}")
    return EXIT_OK if s["success"] else EXIT_PLAN_FAILED


def register(app: typer.Typer) -> None:
    app.command("plan")(plan)
