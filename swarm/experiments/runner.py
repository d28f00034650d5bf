"""Run many trials through an executor (worker processes here, or a dask cluster), appending rows
to a CSV.

A row is written as soon as its trial finishes, so an interrupted sweep resumes where it
stopped: trials whose key is already in the file are skipped. Only this process writes the
file: an executor computes rows and hands them back.
"""

from __future__ import annotations

import csv
import multiprocessing as mp
import os
import signal
import sys
import threading
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from swarm.experiments.trials import run_trial, widen_header

__all__ = ["EXECUTORS", "Executor", "LocalPool", "reuse_rows", "run_trials"]

EXECUTORS = ("local", "dask")  # swarm experiment --executor


class Executor(Protocol):
    """Where a sweep's runs compute. `imap_unordered(fn, runs)` yields `fn(run)` for every run, in
    the order they finish; closing the generator (the runner does, in `finally`) stops what is
    still running or waiting."""

    def imap_unordered(self, fn: Callable[[object], dict], runs: list) -> Generator[dict, None, None]: ...


@dataclass(frozen=True)
class LocalPool:
    """Worker processes on this machine (spawned: no fork after the parent's imports); 1 runs in
    this process, None one per core."""

    workers: int | None = None

    def imap_unordered(self, fn: Callable[[object], dict], runs: list) -> Generator[dict, None, None]:
        workers = self.workers or os.cpu_count() or 1
        if workers == 1 or not runs:
            yield from map(fn, runs)
            return
        pool = mp.get_context("spawn").Pool(workers, initializer=_leave_sigint_to_the_parent)
        try:
            yield from pool.imap_unordered(fn, runs)
        finally:
            pool.terminate()
            pool.join()


def _leave_sigint_to_the_parent() -> None:
    """A pool worker ignores Ctrl-C (the terminal sends it to the whole process group): the parent
    stops the sweep and terminates the pool, without a traceback from every worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _done_keys(path: Path) -> set[str]:
    if not path.exists():
        return set()
    with path.open() as f:
        return {row["key"] for row in csv.DictReader(f)}


def run_trials(
    trials: Iterable, path: Path, workers: int | None = None, progress: Callable[[int, int, dict], None] | None = None,
    fn: Callable[[object], dict] = run_trial, fields: list[str] | None = None, executor: Executor | None = None,
) -> int:
    """Run the trials (anything with a unique `.key`; `fn(trial)` gives its row) not yet in `path`.
    Trials with a `.computation_key` share runs; their rows take the trial's `.method` and `.delay`.
    `fields`: the CSV's columns (default: the first trial's `.fields`). `executor`: where the runs
    compute (default `LocalPool(workers)`)."""
    trials = list(trials)
    if fields is None:
        fields = trials[0].fields if trials else []
    executor = executor if executor is not None else LocalPool(workers)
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
    if not path.exists():
        with path.open("w", newline="") as f:
            csv.DictWriter(f, fieldnames=fields).writeheader()
    # `kill PID` (SIGTERM) or a closed terminal (SIGHUP) ends the sweep like Ctrl-C: through
    # the `finally` below, which stops the executor's work instead of leaving it orphaned
    restore = _exit_on_signals((signal.SIGTERM, signal.SIGHUP))
    rows = executor.imap_unordered(fn, runs)
    try:
        n = 0
        for row in rows:
            for t in members[row["key"]]:
                r = row if t.key == row["key"] else {**row, **_own(t)}
                # the file is opened for each row: a file replaced while the sweep runs (a
                # checkout, an editor) gets the row, where a held handle would write to the
                # unlinked old one and lose every row from then on
                with path.open("a", newline="") as f:
                    csv.DictWriter(f, fieldnames=fields).writerow(r)
                n += 1
                if progress:
                    progress(n, len(todo), r)
    finally:
        rows.close()
        restore()
    return len(todo)


def _own(t) -> dict:
    """The columns of a shared run's row that are the trial's own (its key, method, delay, cell)."""
    own = getattr(t, "own", None)
    return own if own is not None else {"key": t.key, "method": t.method, "delay_prob": t.delay.delay_prob, "max_delay": t.delay.max_delay}


def reuse_rows(path: Path, sources: Iterable[Path], trials: Iterable, fields: list[str]) -> int:
    """Copy into `path` the rows of other trials.csv files whose key is one of `trials` and not yet
    in `path`: an equal key is an equal computation of the in-process engine, so the row is the
    one a run would give. Columns a source lacks are taken from the trial (`own`) or left empty.
    Returns the rows copied."""
    by_key = {t.key: t for t in trials}
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        widen_header(path, fields)
    done = _done_keys(path)
    if not path.exists():
        with path.open("w", newline="") as f:
            csv.DictWriter(f, fieldnames=fields).writeheader()
    n = 0
    for src in sources:
        with Path(src).open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get("key") in by_key and r["key"] not in done]
        with path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore", restval="")
            for r in rows:
                w.writerow({**{k: v for k, v in _own(by_key[r["key"]]).items() if r.get(k) in (None, "")}, **{k: v for k, v in r.items() if v != ""}})
                done.add(r["key"])
                n += 1
    return n


def _exit_on_signals(signums) -> Callable[[], None]:
    """Make each signal raise SystemExit(128 + signum) in the main thread; returns the undo."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    old = {s: signal.signal(s, lambda n, _f: sys.exit(128 + n)) for s in signums}

    def restore() -> None:
        for s, h in old.items():
            signal.signal(s, h)

    return restore
