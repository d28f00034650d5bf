"""`swarm up` and `swarm agent`: the deployed, multi-process runtime (registered into swarm/cli.py)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer

from swarm.errors import ConfigError

__all__ = ["up", "agent", "register", "DEFAULT_PERIOD_MS"]

# 8 agents on 2 cores: an iteration of all agents costs ~0.3-1 s of CPU early in the
# run (SQP steps over 8 copies, many OSQP iterations), ~0.2 s later; see docs/deploy.md
DEFAULT_PERIOD_MS = 1000.0
DISTRIBUTED = ("da", "lb", "fp", "rb", "fc")


def _check(name: str, ok: bool, value, allowed: str) -> None:
    if not ok:
        raise ConfigError(name, value, allowed)


def up(
    agents: int = typer.Option(8, "--agents", "-n", help="Agent processes to spawn here (ids 0..n-1)."),
    method: str = typer.Option("da", "--method", "-m", help="da, lb, fp, rb or fc (distributed methods only)."),
    delay_prob: float = typer.Option(0.0, "--delay-prob", help="Probability in [0, 1] that the proxy delays a message."),
    max_delay: int = typer.Option(2, "--max-delay", help="Largest delay in iterations (1 <= d_max < K when delaying)."),
    drop_prob: float = typer.Option(0.0, "--drop-prob", help="Probability in [0, 1] that the proxy drops a message."),
    seed: int = typer.Option(0, "--seed", help="Seed (>= 0) of the delay realisation and the start jitter."),
    period_ms: float = typer.Option(DEFAULT_PERIOD_MS, "--period-ms", help="Iteration period T in ms, [10, 600000]."),
    iterations: int = typer.Option(30, "--iterations", help="ADMM iterations (>= 1); the run lasts iterations x T."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output folder (default recordings/<run>)."),
    listen: str = typer.Option("tcp/127.0.0.1:7447", "--listen", help="Endpoint of the embedded router, tcp/HOST:PORT."),
    wait_for: Optional[int] = typer.Option(None, "--wait-for", help="Start the clock once this many agents (local + joined) are on the roster (>= --agents)."),
    run: Optional[str] = typer.Option(None, "--run", help="Run id ([A-Za-z0-9_-], default run-<date>-<time>)."),
    horizon: Optional[int] = typer.Option(None, "--horizon", help="Planning horizon K in knots (>= 2; default: the shared configuration)."),
    wait_timeout: float = typer.Option(120.0, "--wait-timeout", help="Seconds to wait for the roster and for readiness (> 0)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No live progress; only the result lines."),
) -> None:
    """Run the circle swap as a real distributed system: router, proxy, recorder, one process per agent."""
    from agent.admm import ADMMConfig
    from bridge.delay import DelayConfig
    from sim.scenarios.trajopt import CircleSwapConfig
    from swarm.plan import PlanConfig
    from swarm.procs import check_endpoint, check_run_id
    from swarm.shared_params import SHARED
    from swarm.up import EXIT_OK, UpConfig, run_up

    _check("--method", method in DISTRIBUTED, method, f"one of {', '.join(DISTRIBUTED)}")
    _check("--wait-for", wait_for is None or wait_for >= max(2, agents), wait_for, f">= max(2, --agents={agents})")
    _check("--agents", agents >= (0 if wait_for is not None else 2), agents, ">= 2 (>= 0 with --wait-for)")
    _check("--delay-prob", 0.0 <= delay_prob <= 1.0, delay_prob, "[0, 1]")
    _check("--drop-prob", 0.0 <= drop_prob <= 1.0, drop_prob, "[0, 1]")
    _check("--seed", seed >= 0, seed, "an integer >= 0")
    _check("--period-ms", 10.0 <= period_ms <= 600_000.0, period_ms, "[10, 600000] ms")
    _check("--iterations", iterations >= 1, iterations, ">= 1")
    _check("--wait-timeout", wait_timeout > 0, wait_timeout, "> 0 s")
    K = SHARED.scenario.K if horizon is None else horizon
    _check("--horizon", K >= 2, horizon, ">= 2")
    lo = 1 if delay_prob > 0 else 0
    _check("--max-delay", lo <= max_delay < K, max_delay, f"{lo} <= max_delay < K={K}")
    check_endpoint("--listen", listen)
    run = run or time.strftime("run-%Y%m%d-%H%M%S")
    check_run_id(run)
    delay = DelayConfig(delay_prob, max_delay, drop_prob, seed)
    n = wait_for if wait_for is not None else agents
    sc = CircleSwapConfig(**{**SHARED.scenario_kwargs(), "n_agents": n, "K": K})
    admm = ADMMConfig(**{**SHARED.admm_kwargs(), "method": method, "d_max": delay.d_max, "r_min": sc.r_min})
    plan = PlanConfig(scenario=sc, admm=admm, delay=delay, iterations=iterations)
    out = out or Path("recordings") / run
    cfg = UpConfig(plan=plan, run=run, out=out, agents=agents, wait_for=wait_for, listen=listen, period_s=period_ms / 1e3, wait_timeout_s=wait_timeout, progress=not quiet)
    if not quiet:
        typer.echo(f"swarm up: run {run}, router on {listen}, output {out}")
    res = run_up(cfg)
    s = res.summary
    if s is not None:
        m = s["messages"]
        status = "SUCCESS" if s["success"] else "FAILURE"
        typer.echo(
            f"{status}: {method} N={len(s['goal_errors'])} P_delay={delay_prob} d_max={max_delay} seed={seed} period={period_ms:.0f}ms  "
            f"cost={s['cost']:.3f}  min_sep={s['min_separation']:.3f}  collisions={s['collisions']}  max_goal_err={max(s['goal_errors']):.3f}  "
            f"staleness mean={s['staleness']['mean']:.2f} max={s['staleness']['max']}  "
            f"messages sent={m['sent']} recorded={m['recorded']} dropped={m['dropped_by_proxy']} rejected={m['rejected']}  "
            f"late={s['timings']['late_iterations']}  wall={s['timings']['wall_s']:.1f}s"
        )
    else:
        typer.echo(f"FAILED: {res.reason}", err=True)
    if res.pids:
        typer.echo("pids: " + " ".join(f"{r}={p}" for r, p in res.pids.items()))
    for p in res.paths:
        typer.echo(f"wrote {p}")
    if res.code != EXIT_OK and s is not None:
        typer.echo(res.reason, err=True)
    raise typer.Exit(res.code)


def agent(
    connect: str = typer.Option("tcp/127.0.0.1:7447", "--connect", help="Router endpoint, tcp/HOST:PORT."),
    run: str = typer.Option(..., "--run", help="Run id to join."),
    id: Optional[int] = typer.Option(None, "--id", help="Agent id (>= 0); default: the lowest id not on the roster."),
    setup_timeout: float = typer.Option(600.0, "--setup-timeout", help="Seconds to wait for the run's setup (> 0)."),
) -> None:
    """Join a running `swarm up` as one more agent process."""
    import zenoh

    from agent.node import run_node
    from swarm.procs import check_endpoint, check_run_id

    check_endpoint("--connect", connect)
    check_run_id(run)
    _check("--id", id is None or id >= 0, id, "an integer >= 0")
    _check("--setup-timeout", setup_timeout > 0, setup_timeout, "> 0 s")
    zenoh.init_log_from_env_or("error")
    raise typer.Exit(run_node(connect, run, id, None, setup_timeout))


def register(app: typer.Typer) -> None:
    app.command("up")(up)
    app.command("agent")(agent)


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (`python -m swarm.cli_deploy up ...`) with the house error handling."""
    from swarm.cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    import sys

    sys.exit(main())
