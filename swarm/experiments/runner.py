"""Run many trajectory-optimisation trials in worker processes, appending rows to a CSV.

A row is written as soon as its trial finishes, so an interrupted sweep resumes where it
stopped: trials whose key is already in the file are skipped.
"""

from __future__ import annotations

import csv
import multiprocessing as mp
import os
import signal
import sys
import threading
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from agent.admm import ADMMConfig
from bridge.delay import DelayConfig
from sim.scenarios.trajopt import CircleSwapConfig
from swarm.experiments.zenoh_trials import ZenohOptions, up_trial_summary
from swarm.run.inproc import run_plan
from swarm.run.spec import OneShot

__all__ = ["Trial", "run_trial", "run_trials", "FIELDS"]

FIELDS = [
    "key", "tag", "method", "global_update", "delay_prob", "max_delay", "seed", "success", "collisions",
    "min_separation", "max_goal_error", "cost", "final_primal", "final_dual", "final_primal_owner",
    "final_disagreement", "solver_failures", "staleness_mean", "solve_ms_median", "wall_s", "solver",
]


@dataclass(frozen=True)
class Trial:
    tag: str  # names the shared configuration (e.g. a sweep point)
    scenario: CircleSwapConfig
    admm: ADMMConfig
    delay: DelayConfig
    iterations: int = 30
    zenoh: ZenohOptions | None = None  # None: the in-process engine; else a `swarm up` tree per trial

    @property
    def method(self) -> str:
        return self.admm.method  # as MPCTrial.method: the runner names a row's method by it

    @property
    def key(self) -> str:
        k = f"{self.tag}|{self.admm.method}|{self.admm.global_update}|{self.delay.delay_prob}|{self.delay.max_delay}|{self.delay.seed}|{self.admm.solver.backend}"
        return k if self.zenoh is None else f"{k}|zenoh"

    @property
    def computation_key(self) -> str:
        """Trials with equal computation keys compute bit-identical results (one run serves all).

        With nothing delayed or dropped every message is fresh (staleness 0), so max_delay
        plays no part, d_max is 0 and DA, LB and FP all use rho_base everywhere; under the
        `full` global update their arithmetic is then the same operation for operation
        (tests/swarm/experiments/test_runner.py checks it). `avg` is not merged: DA's weighted
        average equals LB/FP's plain one only up to rounding. The centralised reference
        never sees the delay model.
        """
        if self.zenoh is not None:  # over sockets every run has its own timing: never merged
            return self.key
        solver = self.admm.solver.backend
        if self.admm.method == "central":  # one joint solve, no messages: the delay model plays no part
            return f"{self.tag}|central|{self.admm.global_update}|-|-|{self.delay.seed}|{solver}"
        if self.delay.delay_prob > 0 or self.delay.drop_prob > 0:
            return self.key
        method = "da|lb|fp" if self.admm.method in ("da", "lb", "fp") and self.admm.global_update == "full" else self.admm.method
        return f"{self.tag}|{method}|{self.admm.global_update}|0|-|{self.delay.seed}|{solver}"


def run_trial(trial: Trial) -> dict:
    admm = replace(trial.admm, d_max=trial.delay.d_max, r_min=trial.scenario.r_min)
    plan = OneShot(scenario=trial.scenario, admm=admm, delay=trial.delay, iterations=trial.iterations)
    s = run_plan(plan).summary if trial.zenoh is None else up_trial_summary(trial.key, trial.zenoh, plan=plan)
    last = lambda v: v[-1] if v else float("nan")  # noqa: E731
    return {
        "key": trial.key,
        "tag": trial.tag,
        "method": admm.method,
        "global_update": admm.global_update,
        "delay_prob": trial.delay.delay_prob,
        "max_delay": trial.delay.max_delay,
        "seed": trial.delay.seed,
        "success": int(s["success"]),
        "collisions": s["collisions"],
        "min_separation": s["min_separation"],
        "max_goal_error": max(s["goal_errors"]),
        "cost": s["cost"],
        "final_primal": last(s["primal_residual"]),
        "final_dual": last(s["dual_residual"]),
        # the deployed summary has no owner-residual / disagreement series (agents do not share them)
        "final_primal_owner": last(s.get("primal_residual_owner", [])),
        "final_disagreement": last(s.get("disagreement", [])),
        "solver_failures": s["solver_failures"],
        "staleness_mean": s["staleness"]["mean"],
        "solve_ms_median": s["timings"]["solve_ms_median"],
        "wall_s": s["timings"]["wall_s"],
        "solver": admm.solver.backend,
    }


def _done_keys(path: Path) -> set[str]:
    if not path.exists():
        return set()
    with path.open() as f:
        return {row["key"] for row in csv.DictReader(f)}


def run_trials(
    trials: Iterable, path: Path, workers: int | None = None, progress: Callable[[int, int, dict], None] | None = None,
    fn: Callable[[object], dict] = run_trial, fields: list[str] = FIELDS,
) -> int:
    """Run the trials (anything with a unique `.key`; `fn(trial)` gives its row) not yet in `path`.
    Trials with a `.computation_key` share runs; their rows take the trial's `.method` and `.delay`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    done = _done_keys(path)
    todo = [t for t in trials if t.key not in done]
    # one run per computation (see Trial.computation_key); its row is written for every
    # trial it stands for, with that trial's own key, method and max_delay
    groups: dict[str, list] = {}
    for t in todo:
        groups.setdefault(getattr(t, "computation_key", t.key), []).append(t)
    runs = [g[0] for g in groups.values()]
    members = {g[0].key: g for g in groups.values()}
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        if new:
            w.writeheader()
            f.flush()
        workers = workers or os.cpu_count() or 1
        if workers == 1:
            it = map(fn, runs)
            pool = None
        else:
            pool = mp.get_context("spawn").Pool(workers)
            it = pool.imap_unordered(fn, runs)
        # `kill PID` (SIGTERM) or a closed terminal (SIGHUP) ends the sweep like Ctrl-C: through
        # the `finally` below, which stops the workers instead of leaving them orphaned
        restore = _exit_on_signals((signal.SIGTERM, signal.SIGHUP))
        try:
            n = 0
            for row in it:
                for t in members[row["key"]]:
                    r = row if t.key == row["key"] else {**row, "key": t.key, "method": t.method, "delay_prob": t.delay.delay_prob, "max_delay": t.delay.max_delay}
                    w.writerow(r)
                    f.flush()
                    n += 1
                    if progress:
                        progress(n, len(todo), r)
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()
            restore()
    return len(todo)


def _exit_on_signals(signums) -> Callable[[], None]:
    """Make each signal raise SystemExit(128 + signum) in the main thread; returns the undo."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    old = {s: signal.signal(s, lambda n, _f: sys.exit(128 + n)) for s in signums}

    def restore() -> None:
        for s, h in old.items():
            signal.signal(s, h)

    return restore


def read_rows(path: Path) -> list[dict]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k in ("delay_prob", "min_separation", "max_goal_error", "cost", "final_primal", "final_dual", "final_primal_owner", "final_disagreement", "staleness_mean", "wall_s"):
            r[k] = float(r[k]) if r[k] not in ("", "None") else np.nan
        for k in ("max_delay", "seed", "success", "collisions", "solver_failures"):
            r[k] = int(r[k])
    return rows
