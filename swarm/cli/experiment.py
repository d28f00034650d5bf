"""`swarm experiment`: the paper's experiments as one command each (registered into swarm/cli/__init__.py)."""

from __future__ import annotations

import os
import sys
import time
from contextlib import ExitStack
from dataclasses import replace
from datetime import timedelta
from pathlib import Path

import typer

from swarm.cli import _cx
from swarm.cli.params import (
    PANEL_METHOD,
    PANEL_OUTPUT,
    PANEL_RECORDING,
    PANEL_RUNTIME,
    PANEL_SCENARIO,
    Executor,
    SafetyAxis,
    Solver,
    Transport,
    plain,
)
from swarm.core.errors import ConfigError
from swarm.core.limits import MAX_TRIALS, MAX_WORKERS, PERIOD_MS, SEED_MAX, check_int, check_number
from swarm.core import registry
from swarm.experiments.report import safety_of, write_report
from swarm.experiments.runner import EXECUTORS, run_trials
from swarm.experiments.spec import build_trials, in_file, load_spec
from swarm.experiments.trials import read_rows, widen_header
from swarm.experiments.zenoh_trials import TRANSPORTS, ZenohOptions

__all__ = ["experiment", "register", "run_experiment"]


def run_experiment(spec, out: Path, workers: int | None, report_only: bool = False, progress=None, zenoh=None, executor=None) -> dict:
    """Run what is missing from out/trials.csv, then write report.md and figures. Returns facts.
    `zenoh` (a ZenohOptions): every trial through the real multi-process system. `executor` (a
    runner Executor, e.g. a DaskExecutor): where the trials compute; default `workers` processes here."""

    path = out / "trials.csv"
    trials = build_trials(spec, zenoh)
    if trials and path.exists():
        widen_header(path, trials[0].fields)
    t0 = time.time()
    ran = 0
    if not report_only:
        ran = run_trials(trials, path, workers=workers, progress=progress, executor=executor)
    wall = time.time() - t0
    if not path.exists():
        raise ConfigError("--report-only", True, f"only once trials have run: {path} does not exist yet (run without --report-only first)")
    rows = read_rows(path)
    keys = {t.key for t in trials}
    rows = [r for r in rows if r["key"] in keys]
    if len(spec.solver) > 1:  # a solver axis: one report per solver, each like a one-solver experiment
        for s in spec.solver:
            write_report([r for r in rows if r["solver"] == s], replace(spec, solver=(s,)), out / f"solver-{s}", wall_s=None)
    if len(spec.safety) > 1:  # a safety axis: each row set also on its own, like a one-mode experiment

        for f in spec.safety:
            write_report([r for r in rows if safety_of(r) == f], replace(spec, safety=(f,)), out / f"safety-{f}", wall_s=None)
    report = write_report(rows if len(spec.solver) <= 1 else [r for r in rows if r["solver"] == spec.solver[0]], spec, out, wall_s=None if report_only else wall)
    return {"ran": ran, "rows": len(rows), "expected": len(trials), "wall_s": wall, "report": report, "csv": path}


def _builtin_names() -> list[str]:
    """The built-in experiments (swarm/experiments/configs/*.toml), without importing the runner."""
    from importlib import resources

    d = resources.files("swarm.experiments") / "configs"
    return sorted(p.name[: -len(".toml")] for p in d.iterdir() if p.name.endswith(".toml"))


def _complete_name(incomplete: str) -> list[str]:
    return [n for n in _builtin_names() if n.startswith(incomplete)]


def experiment(
    name: str | None = typer.Argument(None, metavar="NAME", autocompletion=_complete_name, show_default=False, help="A built-in experiment: trajopt, trajopt-updates, mpc-circle, warehouse or drones; with --config, the name of its report."),
    config: Path | None = typer.Option(None, "--config", "-c", rich_help_panel=PANEL_SCENARIO, help="A TOML experiment file (copy one from swarm/experiments/configs/)."),
    trials: int | None = typer.Option(None, "--trials", rich_help_panel=PANEL_SCENARIO, help="Override the number of seeds per condition (>= 1)."),
    solver: Solver | None = typer.Option(None, "--solver", case_sensitive=False, rich_help_panel=PANEL_METHOD, help="Local-QP solver of every trial (replaces the config's `solver` axis; default: the config's, else the problem family's)."),
    transport: Transport = typer.Option(Transport.inproc, "--transport", case_sensitive=False, rich_help_panel=PANEL_RUNTIME, help="inproc: the in-process engine (fast); zenoh: each trial a real `swarm up` tree (processes, proxy, recorder, sockets)."),
    period_ms: float | None = typer.Option(None, "--period-ms", rich_help_panel=PANEL_RUNTIME, help="zenoh: iteration period in ms (default swarm up's: trajopt 1000, MPC 150)."),
    workers: int | None = typer.Option(None, "--workers", "-w", rich_help_panel=PANEL_RUNTIME, help="Parallel worker processes (>= 1; default: the cores, 1 with --transport zenoh); with --executor dask the local cluster's, unset with --scheduler."),
    safety: SafetyAxis | None = typer.Option(None, "--safety", case_sensitive=False, rich_help_panel=PANEL_METHOD, help="MPC: the safety filter of every trial, off, on, or both (an axis; replaces the config's `safety`)."),
    keep_recordings: bool = typer.Option(True, "--keep-recordings/--no-keep-recordings", rich_help_panel=PANEL_RECORDING, help="zenoh: keep each trial's run.mcap in OUT/runs/ (summary.json is always kept)."),
    out: Path | None = typer.Option(None, "--out", "-o", rich_help_panel=PANEL_OUTPUT, help="Output folder (default recordings/<experiment>)."),
    report_only: bool = typer.Option(False, "--report-only", rich_help_panel=PANEL_OUTPUT, help="Write report.md and figures from the trials already run."),
    executor: Executor = typer.Option(Executor.local, "--executor", case_sensitive=False, rich_help_panel=PANEL_RUNTIME, help="local (worker processes on this machine) or dask (a dask cluster: a local one of --workers processes, or --scheduler's workers; pip install 'swarm\\[dask]')."),
    scheduler: str | None = typer.Option(None, "--scheduler", metavar="tcp://HOST:PORT", rich_help_panel=PANEL_RUNTIME, help="dask: a running scheduler, tcp://HOST:PORT (default: start a local cluster)."),
    verbose: bool = typer.Option(False, "--verbose", "-v", rich_help_panel=PANEL_OUTPUT, help="dask: show the cluster's log messages (default: errors only)."),
    reuse: list[Path] = typer.Option([], "--reuse", metavar="TRIALS.CSV", rich_help_panel=PANEL_OUTPUT, help="inproc: first copy in the rows of another experiment's trials.csv whose key is a trial of this one (an equal key is an equal computation), instead of running them again; repeatable."),
) -> None:
    """Run an experiment: every method x condition x seed, resumable, with a report and figures.

    Rows land in OUT/trials.csv as each trial ends; an interrupted run continues where it stopped.

    OUT/report.md has the paper's tables with Fisher / Mann-Whitney tests against DA-ADMM; box_*.png and trend.png are its figures.
    """

    transport, solver, safety, executor = plain(transport), plain(solver), plain(safety), plain(executor)

    registry.check()  # a broken plug-in installed: one line naming it, no trial run
    if name is None and config is None:
        raise _cx.UsageError(f"say which experiment: a name ({', '.join(_builtin_names())}) or --config FILE")

    if transport not in TRANSPORTS:
        raise ConfigError("--transport", transport, f"one of {', '.join(TRANSPORTS)}")
    if transport == "inproc" and period_ms is not None:
        raise ConfigError("--period-ms", period_ms, "only with --transport zenoh (the in-process engine has a virtual clock)")
    _check_executor(executor, scheduler, transport)
    if workers is None and scheduler is None:
        # a zenoh trial is already N + 4 processes: one tree at a time unless asked
        workers = 1 if transport == "zenoh" else (os.cpu_count() or 1)
    if workers is not None:
        check_int("--workers", workers, 1, MAX_WORKERS, "(each a process of this machine)")
    if executor == "dask":
        from swarm.experiments.dask_executor import DaskOptions

        dask_opts = DaskOptions(scheduler=scheduler, workers=workers, verbose=verbose)
    spec = load_spec(name, config)
    where = str(config) if config is not None else f"{name}.toml"
    if trials is not None:  # the last seed, seed0 + trials - 1, travels on the wire as a 64-bit integer
        check_int("--trials", trials, 1, min(MAX_TRIALS, SEED_MAX - spec.seed0 + 1))
        spec = replace(spec, trials=trials)
    if period_ms is not None:
        check_number("--period-ms", period_ms, *PERIOD_MS[spec.kind], unit="ms", why=f"for a {spec.kind} experiment")
    if safety is not None:
        modes = {"off": ("off",), "on": ("on",), "both": ("off", "on")}
        if safety not in modes:
            raise ConfigError("--safety", safety, "off, on or both")
        spec = replace(spec, safety=modes[safety])
    if solver is not None:
        spec = replace(spec, solver=(solver,))
    out = out or Path("recordings") / (spec.name if transport == "inproc" else f"{spec.name}-zenoh")
    zenoh = ZenohOptions(out.resolve(), period_ms, keep_recordings) if transport == "zenoh" else None
    try:
        planned = build_trials(spec, zenoh)
    except ConfigError as e:  # a field of the file that --transport zenoh cannot run
        raise in_file(where, e) from None
    keys = {t.key for t in planned}
    if reuse:
        if transport != "inproc":
            raise ConfigError("--reuse", [str(r) for r in reuse], "only with --transport inproc (a zenoh trial's timing is its own)")
        for r in reuse:
            if not Path(r).is_file():
                raise ConfigError("--reuse", str(r), "an existing trials.csv")
        from swarm.experiments.runner import reuse_rows

        n = reuse_rows(out / "trials.csv", reuse, planned, planned[0].fields)
        typer.echo(f"reused {n} rows from {', '.join(map(str, reuse))}")
    if report_only:
        facts = run_experiment(spec, out, workers, True, None, zenoh)
        typer.echo(f"report:  {facts['report']}, from {facts['rows']}/{facts['expected']} trials in {facts['csv']}")
        return
    try:
        with ExitStack() as stack:
            ex = None
            if executor == "dask":
                from swarm.experiments.dask_executor import DaskExecutor, dask_client

                client = stack.enter_context(dask_client(dask_opts))
                ex = DaskExecutor(client)
                if client.dashboard_link:
                    typer.echo(f"dask dashboard: {client.dashboard_link}")
            facts = _run_with_progress(spec, out, workers, zenoh, ex, len(keys))
    except (KeyboardInterrupt, SystemExit) as e:  # Ctrl-C, or `kill PID` (the runner's SystemExit(128 + signal))
        path = out / "trials.csv"
        kept = _rows_of(path, keys)
        typer.echo(f"interrupted: {kept}/{len(keys)} trials are done, their rows kept in {path}; the same command resumes with the other {len(keys) - kept}", err=True)
        if isinstance(e, KeyboardInterrupt):
            raise typer.Exit(130) from None
        raise
    typer.echo(f"{facts['rows']}/{facts['expected']} trials ({facts['ran']} run now in {facts['wall_s']:.0f} s)")
    typer.echo(f"trials:  {facts['csv']}")
    typer.echo(f"report:  {facts['report']}")


def _rows_of(path: Path, keys: set[str]) -> int:
    """The rows of trials.csv that are trials of this experiment."""
    import csv

    if not path.exists():
        return 0
    with path.open(newline="") as f:
        return sum(r.get("key") in keys for r in csv.DictReader(f))


def _check_executor(executor: str, scheduler: str | None, transport: str) -> None:

    if executor not in EXECUTORS:
        raise ConfigError("--executor", executor, f"one of {', '.join(EXECUTORS)}")
    if executor != "dask":
        if scheduler is not None:
            raise ConfigError("--scheduler", scheduler, "only with --executor dask")
        return
    from swarm.experiments.dask_executor import check_scheduler, require_distributed

    require_distributed()
    if scheduler is not None:
        check_scheduler(scheduler)
    if transport == "zenoh":
        # a zenoh trial is N + 4 processes on the wall clock, on its host's loopback, leaving its
        # run folder on that host's disk; and a cancelled dask task runs on to its end
        raise ConfigError("--transport", transport, "inproc with --executor dask (a zenoh trial is a `swarm up` tree on its worker's "
                          "loopback with its run folder on that worker's disk): use --executor local for zenoh")


def _run_with_progress(spec, out: Path, workers: int | None, zenoh, executor, total: int) -> dict:
    """run_experiment with its progress shown: a bar on a terminal, else (a log file, a pipe, CI)
    one flushed line per finished trial, so a long sweep's log says how far it is."""
    if not sys.stdout.isatty():
        return run_experiment(spec, out, workers, False, _trial_lines(spec, total), zenoh, executor)
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), TextColumn("{task.fields[last]}")) as bar:
        task = bar.add_task(spec.name, total=total, last="")
        done_before = [None]

        def progress(n: int, todo: int, row: dict) -> None:
            if done_before[0] is None:
                done_before[0] = total - todo
                bar.update(task, completed=done_before[0])
            bar.update(task, completed=done_before[0] + n, last=f"{row['key']} success={row['success']}")

        return run_experiment(spec, out, workers, False, progress, zenoh, executor)


def _trial_lines(spec, total: int):
    """The runner's progress callback that prints `trial 12/150 done: mpc circle da P=0.2 seed 3:
    success, 41.2 s (ETA 0:35:10)`; the ETA from this run's mean time per finished trial."""
    t0 = time.monotonic()
    done_before: list[int] = []

    def progress(n: int, todo: int, row: dict) -> None:
        if not done_before:
            done_before.append(total - todo)
        eta = (time.monotonic() - t0) / n * (todo - n)
        ok = "success" if str(row.get("success")) in ("1", "True") else "failure"
        typer.echo(f"trial {done_before[0] + n}/{total} done: {_trial_name(spec, row)}: {ok}, {_num(row.get('wall_s'), '.1f')} s (ETA {timedelta(seconds=round(eta))})")

    return progress


def _num(v, fmt: str = "g") -> str:
    try:
        return format(float(v), fmt)
    except (TypeError, ValueError):
        return str(v)


def _trial_name(spec, row: dict) -> str:
    """What makes the trial, in words: the axes of the experiment that have more than one value."""
    parts = [spec.kind, *([row.get("scenario")] if spec.kind == "mpc" else []), row.get("method")]
    if len(spec.global_update) > 1 and row.get("method") not in ("fc", "central"):
        parts.append(row.get("global_update"))
    parts.append(f"P={_num(row.get('delay_prob'))}")
    if len(spec.max_delay) > 1:
        parts.append(f"d_max={row.get('max_delay')}")
    if len(spec.solver) > 1:
        parts.append(row.get("solver"))
    if len(spec.safety) > 1:
        parts.append(f"safety {row.get('safety')}")
    parts.append(f"seed {row.get('seed')}")
    return " ".join(str(p) for p in parts)


def register(app: typer.Typer) -> None:
    app.command("experiment")(experiment)
