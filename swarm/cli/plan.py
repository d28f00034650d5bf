"""`swarm plan`: one trajectory optimisation in the in-process engine."""

from __future__ import annotations

from pathlib import Path

import typer

from swarm.cli.params import (
    PANEL_METHOD,
    PANEL_NETWORK,
    PANEL_OUTPUT,
    PANEL_SCENARIO,
    GlobalUpdate,
    Method,
    Solver,
    plain,
)
from swarm.core.errors import ConfigError

__all__ = ["METHOD_HELP", "SOLVER_HELP", "plan", "register"]

SOLVER_HELP = "Local-QP solver: osqp, piqp, or hybrid (OSQP capped, PIQP for the solves that reach the cap); default: the problem family's (docs/sweeps/solver.md)."
METHOD_HELP = "da (delay-aware), lb (lower-bound), fp (fixed penalty), rb (residual balancing), fc (fixed-constraint) or central (joint QP reference)."


def _check_range(name: str, value, lo=None, hi=None, lo_open=False, allowed: str | None = None) -> None:
    bad = (lo is not None and (value <= lo if lo_open else value < lo)) or (hi is not None and value > hi)
    if bad:
        raise ConfigError(name, value, allowed or f"[{lo}, {hi}]")


def plan(
    agents: int = typer.Option(8, "--agents", "-n", rich_help_panel=PANEL_SCENARIO, help="Number of robots on the circle (>= 2)."),
    neighbourhood: int | None = typer.Option(None, "--neighbourhood", rich_help_panel=PANEL_SCENARIO, help="k nearest agents (self included) instead of all agents."),
    margin: float | None = typer.Option(None, "--margin", rich_help_panel=PANEL_SCENARIO, help="Collision margin over r_min in metres (>= 0); default: the shared configuration."),
    method: Method = typer.Option(Method.da, "--method", "-m", case_sensitive=False, rich_help_panel=PANEL_METHOD, help=METHOD_HELP),
    iterations: int = typer.Option(30, "--iterations", rich_help_panel=PANEL_METHOD, help="ADMM iterations (>= 1)."),
    sqp_steps: int = typer.Option(5, "--sqp-steps", rich_help_panel=PANEL_METHOD, help="Re-linearisations of the collision constraints per iteration (>= 1)."),
    global_update: GlobalUpdate = typer.Option(GlobalUpdate.full, "--global-update", case_sensitive=False, rich_help_panel=PANEL_METHOD, help="full = sum(y + rho x)/sum(rho), avg = the paper's weighted average."),
    solver: Solver | None = typer.Option(None, "--solver", case_sensitive=False, rich_help_panel=PANEL_METHOD, help=SOLVER_HELP),
    delay_prob: float = typer.Option(0.0, "--delay-prob", rich_help_panel=PANEL_NETWORK, help="Probability in [0, 1] that a message is delayed, per link, round and iteration."),
    max_delay: int = typer.Option(2, "--max-delay", rich_help_panel=PANEL_NETWORK, help="Largest delay in iterations (1 <= d_max < K); delays are uniform on 1..d_max."),
    drop_prob: float = typer.Option(0.0, "--drop-prob", rich_help_panel=PANEL_NETWORK, help="Probability in [0, 1] that a message is lost (beyond the paper)."),
    seed: int = typer.Option(0, "--seed", rich_help_panel=PANEL_NETWORK, help="Seed (>= 0) of the delay realisation and the start jitter."),
    out: Path = typer.Option(None, "--out", "-o", rich_help_panel=PANEL_OUTPUT, help="Output folder for summary.json and trajectories.npz (default recordings/plan-<method>-<seed>)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", rich_help_panel=PANEL_OUTPUT, help="Print only the output paths."),
) -> None:
    """Plan the circle swap once (trajectory optimisation) in the in-process engine."""
    from agent.admm import ADMMConfig
    from agent.policies import METHODS
    from agent.qp_solvers import with_backend
    from bridge.delay import DelayConfig
    from sim.scenarios.trajopt import CircleSwapConfig
    from swarm.run.inproc import run_plan
    from swarm.run.outputs import write_outputs
    from swarm.run.shared import SHARED
    from swarm.run.spec import OneShot

    method, global_update, solver = map(plain, (method, global_update, solver))
    if method not in METHODS:
        raise ConfigError("--method", method, f"one of {', '.join(METHODS)}")
    _check_range("--agents", agents, 2, None, allowed=">= 2")
    _check_range("--delay-prob", delay_prob, 0.0, 1.0, allowed="[0, 1]")
    _check_range("--drop-prob", drop_prob, 0.0, 1.0, allowed="[0, 1]")
    _check_range("--seed", seed, 0, None, allowed="an integer >= 0")
    _check_range("--iterations", iterations, 1, None, allowed=">= 1")
    _check_range("--sqp-steps", sqp_steps, 1, None, allowed=">= 1")
    if global_update not in ("full", "avg"):
        raise ConfigError("--global-update", global_update, "one of full, avg")
    K = SHARED.scenario.K
    _check_range("--max-delay", max_delay, 1 if delay_prob > 0 else 0, K - 1, allowed=f"{1 if delay_prob > 0 else 0} <= max_delay < K={K} (the planning horizon in knots)")
    if margin is not None:
        _check_range("--margin", margin, 0.0, None, allowed=">= 0")
    if neighbourhood is not None:
        _check_range("--neighbourhood", neighbourhood, 1, agents, allowed=f"1..{agents}")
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
        status = "SUCCESS" if s["success"] else "FAILURE"
        typer.echo(
            f"{status}: {method} N={agents} P_delay={delay_prob} d_max={max_delay} seed={seed} solver={admm.solver.backend}  "
            f"cost={s['cost']:.3f}  min_sep={s['min_separation']:.3f} (r_min={sc.r_min})  collisions={s['collisions']}  "
            f"max_goal_err={max(s['goal_errors']):.3f}  final_primal={pr:.3g}  wall={s['timings']['wall_s']:.1f}s"
        )
    typer.echo(f"wrote {sp}\nwrote {tp}")


def register(app: typer.Typer) -> None:
    app.command("plan")(plan)
