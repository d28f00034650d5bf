"""Sweeps on a dask cluster (`swarm experiment --executor dask`): a local one of worker processes,
or the workers of a running scheduler on other machines.

A run's Trial travels to its worker pickled and carries all it needs (a worker only has the
package installed); its row comes back, and only the client writes trials.csv.
"""

from __future__ import annotations

import importlib.metadata
import logging
import os
import re
import signal
from collections.abc import Callable, Generator, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from swarm.core.errors import ConfigError

__all__ = ["INSTALL_HINT", "DaskExecutor", "DaskOptions", "check_scheduler", "check_workers", "dask_client", "require_distributed"]

INSTALL_HINT = "pip install 'swarm[dask]'"
CONNECT_TIMEOUT_S = 10.0
WORKERS_TIMEOUT_S = 60.0  # a scheduler with no worker at all after this is a setup error, not a slow sweep
CLOSE_TIMEOUT_S = 10.0
_SCHEDULER = re.compile(r"^tcp://([A-Za-z0-9.\-]+|\[[0-9a-fA-F:]+\]):(\d{1,5})$")


def check_scheduler(address: str) -> str:
    m = _SCHEDULER.match(address)
    if not m or not 1 <= int(m.group(2)) <= 65535:
        raise ConfigError("--scheduler", address, "tcp://HOST:PORT with PORT in 1..65535 (the address `dask scheduler` prints)")
    return address


def require_distributed():
    """The `distributed` module, or a ConfigError telling how to install it."""
    try:
        import distributed
    except ImportError:
        raise ConfigError("--executor", "dask", f"local, or dask once its package is installed ({INSTALL_HINT})") from None
    return distributed


@dataclass(frozen=True)
class DaskOptions:
    """Which cluster: `scheduler` None starts a local one of `workers` single-threaded processes
    (None: one per core); else the running scheduler at tcp://HOST:PORT, whose workers are its own."""

    scheduler: str | None = None
    workers: int | None = None
    dashboard: str | None = "127.0.0.1:8787"  # the local cluster's dashboard address (another port if taken)
    verbose: bool = False  # distributed's log messages from INFO up; else errors only

    def __post_init__(self) -> None:
        if self.scheduler is not None:
            check_scheduler(self.scheduler)
            if self.workers is not None:
                raise ConfigError("--workers", self.workers, "unset with --scheduler (the scheduler's workers run the trials: start them with `dask worker`)")
        if self.workers is not None and self.workers < 1:
            raise ConfigError("--workers", self.workers, ">= 1")


def _ignore_sigint() -> None:
    """On a worker, in its event-loop thread (the process's main thread)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def dask_client(opts: DaskOptions) -> Iterator:
    """A `distributed.Client` of the cluster `opts` names; closed on exit, with the local cluster
    it started."""
    distributed = require_distributed()
    log = logging.getLogger("distributed")
    old_level = log.level
    level = logging.INFO if opts.verbose else logging.ERROR
    log.setLevel(level)
    cluster = client = None
    try:
        if opts.scheduler is None:
            cluster = distributed.LocalCluster(
                n_workers=opts.workers or os.cpu_count() or 1, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=opts.dashboard, silence_logs=level,
            )
            client = distributed.Client(cluster, set_as_default=False)
            # Ctrl-C in a terminal reaches the whole process group: the workers leave it to this
            # process, which cancels the sweep and closes them (no traceback from each worker)
            client.run(_ignore_sigint)
        else:
            try:
                client = distributed.Client(opts.scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
            except OSError as e:
                raise ConfigError("--scheduler", opts.scheduler, f"a running scheduler, reachable within {CONNECT_TIMEOUT_S:.0f} s (start one with `dask scheduler`; {e})") from None
            try:
                client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
            except TimeoutError:
                raise ConfigError("--scheduler", opts.scheduler, f"a scheduler with a worker within {WORKERS_TIMEOUT_S:.0f} s (start them with `dask worker {opts.scheduler}`)") from None
            check_workers(client, opts.scheduler)
        yield client
    finally:
        if client is not None:
            client.close(timeout=CLOSE_TIMEOUT_S)
        if cluster is not None:
            cluster.close(timeout=CLOSE_TIMEOUT_S)
        log.setLevel(old_level)


def check_workers(client, scheduler: str) -> None:
    """Every worker now connected has this swarm version installed: a run is only the local one
    if the same code computes it (workers that join later are not checked)."""
    mine = importlib.metadata.version("swarm")
    # a stdlib function, pickled by name: it runs on a worker without swarm too
    theirs = client.run(importlib.metadata.version, "swarm", on_error="return")
    bad = {w: v for w, v in theirs.items() if v != mine}
    if bad:
        found = ", ".join(f"{w}: {v if isinstance(v, str) else 'not installed'}" for w, v in sorted(bad.items()))
        raise ConfigError("--scheduler", scheduler, f"workers with swarm {mine} installed, as here ({INSTALL_HINT} on each); found {found}")


@dataclass(frozen=True)
class DaskExecutor:
    """The runner's Executor on a dask cluster: every run a task; rows yielded as tasks finish
    (`distributed.as_completed`). Closing the generator cancels the tasks not yet finished: a
    waiting one never starts, a running one's result is dropped (a worker cannot stop a task
    midway; a local cluster's workers end with the cluster)."""

    client: object  # a distributed.Client
    timeout_s: float | None = None  # for the whole sweep (TimeoutError after); None: as long as it takes

    def imap_unordered(self, fn: Callable[[object], dict], runs: list) -> Generator[dict, None, None]:
        if not runs:
            return
        from distributed import as_completed

        # pure=False: every run its own task, never merged with an equal-looking one by hashing
        pending = set(self.client.map(fn, runs, pure=False))
        try:
            for future, row in as_completed(list(pending), loop=self.client.loop, with_results=True, timeout=self.timeout_s):
                pending.discard(future)
                yield row
        finally:
            if pending:
                self.client.cancel(list(pending))
