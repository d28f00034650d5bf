"""Run many trials in worker processes, appending rows to a CSV.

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
from collections.abc import Callable, Iterable
from pathlib import Path

from swarm.experiments.trials import run_trial

__all__ = ["run_trials"]


def _done_keys(path: Path) -> set[str]:
    if not path.exists():
        return set()
    with path.open() as f:
        return {row["key"] for row in csv.DictReader(f)}


def run_trials(
    trials: Iterable, path: Path, workers: int | None = None, progress: Callable[[int, int, dict], None] | None = None,
    fn: Callable[[object], dict] = run_trial, fields: list[str] | None = None,
) -> int:
    """Run the trials (anything with a unique `.key`; `fn(trial)` gives its row) not yet in `path`.
    Trials with a `.computation_key` share runs; their rows take the trial's `.method` and `.delay`.
    `fields`: the CSV's columns (default: the first trial's `.fields`)."""
    trials = list(trials)
    if fields is None:
        fields = trials[0].fields if trials else []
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
