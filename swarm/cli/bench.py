"""`swarm bench`: timings measured on this machine, as one JSON object."""

from __future__ import annotations

import json

import typer
from swarm.bench.deploy import bench_deploy
from swarm.bench.inproc import run_bench

__all__ = ["bench", "register"]


def bench(
    deploy: bool = typer.Option(False, "--deploy", help="Also measure the multi-process system (message round trip, communication share)."),
    quick: bool = typer.Option(False, "--quick", help="Fewer repetitions (for a smoke test; numbers are noisier)."),
    solvers: bool = typer.Option(False, "--solvers", help="Only the local-QP solver backends (local_solve_ms_by_solver, mpc_step_ms_by_solver)."),
    safety: bool = typer.Option(False, "--safety", help="Only the safety filter (safety_filter_ms per robot-step, its share of a control step)."),
) -> None:
    """Print one JSON object of timings measured on this machine."""

    res = run_bench(quick=quick, solvers_only=solvers, safety_only=safety)
    if deploy:

        res["deploy"] = bench_deploy()
    typer.echo(json.dumps(res, indent=2))


def register(app: typer.Typer) -> None:
    app.command("bench")(bench)
