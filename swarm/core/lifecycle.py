"""The life of a deployment process: the shutdown path, parent watching, the waiting loop.

Each process (`agent/node.py`, `bridge/proxy.py`, `swarm/recorder`, `sim/node.py`, `swarm up`)
installs `ShutdownFlag` so SIGINT / SIGTERM end its loop cleanly. A node process's `main()` is
`node_parser` + `node_main`; a node that joins the run's control protocol lives through
`run_lifecycle`.
"""

from __future__ import annotations

import argparse
import os
import queue
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import zenoh

from swarm.core.errors import ConfigError, MessageError
from swarm.core.seal import key_from_env
from swarm.core.transport import check_run_id

__all__ = ["EXIT_INTERRUPTED", "EXIT_OK", "EXIT_PLAN_FAILED", "EXIT_TREE_FAILED", "POLL_S", "Crashed", "InboxLoop", "LifecycleNode", "ShutdownFlag", "Stopped", "init_zenoh_log", "node_main", "guarded", "node_parser", "parent_alive", "run_lifecycle"]

class ShutdownFlag:
    """Set by SIGINT / SIGTERM (or by code); loops poll it or wait on it with a timeout."""

    def __init__(self, install: bool = True) -> None:
        self.event = threading.Event()
        self.signal: int | None = None
        if install and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._handle)
            signal.signal(signal.SIGTERM, self._handle)

    def _handle(self, signum, frame) -> None:
        self.signal = signum
        self.event.set()

    def set(self) -> None:
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float) -> bool:
        return self.event.wait(timeout)


def parent_alive(ppid: int | None) -> bool:
    """False once the process that spawned us is gone (we were re-parented): no orphans."""
    return ppid is None or os.getppid() == ppid


from swarm.core.limits import EXIT_INTERRUPTED, EXIT_OK, EXIT_PLAN_FAILED, EXIT_TREE_FAILED  # noqa: E402 - re-exported: the nodes' codes

POLL_S = 0.2  # longest wait between checks of the shutdown flag and the parent


class Stopped(Exception):
    """The run was stopped (control stop, signal, parent gone) before this node finished."""


class Crashed:
    """A queue item: a transport callback raised (a bug, not a bad message, which is counted). The
    node's own thread raises it again, so the process ends and reports it instead of losing
    messages in silence on Zenoh's thread."""

    def __init__(self, where: str, error: BaseException) -> None:
        self.where, self.error = where, error

    def reraise(self):
        raise RuntimeError(f"{self.where} failed: {type(self.error).__name__}: {self.error}") from self.error


def guarded(callback: Callable, inbox: queue.Queue) -> Callable:
    """`callback` for a transport thread: an exception it raises goes to `inbox` as `Crashed`."""

    def run(*args) -> None:
        try:
            callback(*args)
        except Exception as e:  # noqa: BLE001 - handed to the node's thread, which ends the process
            inbox.put(Crashed(getattr(callback, "__name__", "a callback"), e))

    return run


class InboxLoop:
    """The waiting loop of a node process: Zenoh callbacks only enqueue on `inbox`; the node's
    thread takes items off it with `_handle(item, control)` (the subclass's) until a condition
    holds, a deadline passes, or the run stops (shutdown flag, control stop, parent gone)."""

    inbox: queue.Queue
    stop: ShutdownFlag
    stop_cmd: bool
    parent_pid: int | None

    def _handle(self, item, control: list | None) -> None:
        raise NotImplementedError

    def now_ns(self) -> int:
        """The node's clock (the wall's unless the node has another)."""
        return time.time_ns()

    def _check_alive(self) -> None:
        if self.stop.is_set() or self.stop_cmd:
            raise Stopped("stop requested")
        if not parent_alive(self.parent_pid):
            raise Stopped("parent process gone")

    def _take(self, item, control: list | None) -> None:
        if isinstance(item, Crashed):
            item.reraise()
        self._handle(item, control)

    def _drain(self, control: list | None) -> None:
        while True:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return
            self._take(item, control)

    def pump(self, deadline_ns: int, cond=None, control: list | None = None) -> bool:
        """Deliver arriving messages until `cond()` holds or the deadline passes; returns cond()."""
        while True:
            self._drain(control)  # a late node still takes in everything that has arrived
            # a stop is honoured first: a condition that holds at once (a sim whose agents are all
            # gone awaits no command) would otherwise never let it be seen
            self._check_alive()
            if cond is not None and cond():
                return True
            now = self.now_ns()
            if now >= deadline_ns:
                return cond() if cond is not None else True
            try:
                item = self.inbox.get(timeout=min((deadline_ns - now) / 1e9, POLL_S))
            except queue.Empty:
                continue
            self._take(item, control)

    def wait_setup(self, apply, timeout_s: float, fatal: tuple[str, ...] = ("agent id",)) -> dict:
        """The first setup that `apply(body)` accepts. On an unsealed run one whose config fails
        validation (a foreign setup: ConfigError) is dropped and counted as "setup", and the wait
        goes on: the supervisor repeats its setup until every process is ready; a ConfigError naming
        one of `fatal` is about this process itself (an agent id outside the run) and ends the wait.
        On a sealed run (`sealed`) every setup is the supervisor's: one this process cannot build (a
        method, scenario, model or solver it has no code for, a plug-in not installed here) ends it."""
        deadline = time.monotonic() + timeout_s
        while True:
            body = self.wait_control("setup", max(0.0, deadline - time.monotonic()))
            try:
                apply(body)
                return body
            except ConfigError as e:
                if e.name in fatal or getattr(self, "sealed", False):
                    raise
                self.rejected.add(MessageError("setup", str(e)))
                print(f"dropped a setup that fails validation: {e}", file=sys.stderr, flush=True)

    def wait_control(self, cmd: str, timeout_s: float) -> dict:
        # control messages that arrived after the one returned wait for the next call (a setup
        # dropped by wait_setup must not cost the valid one that came with it)
        got: list[dict] = getattr(self, "_control_backlog", [])
        self._control_backlog = []
        deadline = self.now_ns() + int(timeout_s * 1e9)
        while True:
            if not got:
                self.pump(min(deadline, self.now_ns() + int(POLL_S * 1e9)), control=got)
            for k, body in enumerate(got):
                if body.get("cmd") == cmd:
                    self._control_backlog = got[k + 1 :]
                    return body
            got.clear()
            if self.now_ns() >= deadline:
                raise Stopped(f"no control {cmd!r} within {timeout_s:.0f} s")


def node_parser(prog: str, description: str | None) -> argparse.ArgumentParser:
    """The command line of a node process as `swarm up` spawns it (`python -m <module> --connect
    EP --run RUN --parent-pid PID [--credentials FILE] ...`); the node adds its own options."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--run", required=True)
    ap.add_argument("--parent-pid", type=int, default=None)
    ap.add_argument("--credentials", type=Path, default=None, help="credentials file of a secure run (swarm up --secure)")
    return ap


def init_zenoh_log(terminal: bool) -> None:
    """Zenoh's own log, which its Rust side writes to stdout. A node process's stdout is its
    logs/<role>.log: errors go there, as plain text (NO_COLOR while the logger is made: no ANSI
    colour codes in a file). A command in the user's terminal (a joined `swarm agent`, `swarm
    replay --republish`) leaves its output to its own lines: Zenoh logs nothing there unless
    RUST_LOG asks (a joiner's failures reach it as the run's verdict or a ZError). RUST_LOG, when
    set, chooses the level in both."""
    if terminal:
        if os.environ.get("RUST_LOG"):
            zenoh.try_init_log_from_env()
        return
    before = os.environ.get("NO_COLOR")
    os.environ["NO_COLOR"] = "1"
    try:
        zenoh.init_log_from_env_or("error")
    finally:
        if before is None:
            del os.environ["NO_COLOR"]
        else:
            os.environ["NO_COLOR"] = before


def node_main(ap: argparse.ArgumentParser, argv: list[str] | None, body: Callable[[argparse.Namespace], int]) -> int:
    """Parse the command line, check the run id, quiet Zenoh's log, then `body(args)`; a ConfigError
    (a bad option, or one the body's configs refuse) is one line on stderr and exit code 2.
    `args.seal`: the run's key (swarm/core/seal.py) from the environment swarm up gave the process."""
    a = ap.parse_args(argv)
    init_zenoh_log(terminal=False)
    try:
        check_run_id(a.run)
        a.seal = key_from_env()
        return body(a)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # outside the node's life (opening the session, say): logged, never silent
        traceback.print_exc()
        print(f"fatal: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        return 1


class LifecycleNode(Protocol):
    """A node process on the run's control protocol (the sim; agent/node.py fits it as well)."""

    stop_cmd: bool

    def publish(self, kind: str, payload: dict) -> None: ...

    def wait_control(self, cmd: str, timeout_s: float) -> dict: ...

    def close(self) -> None: ...


def run_lifecycle(node: LifecycleNode, stop: ShutdownFlag, work: Callable[[], str], on_stopped: Callable[[], None] | None = None, on_close: Callable[[], None] | None = None) -> int:
    """The node's life once it is open: `work()` (join, setup, the run; returns the detail of its
    "finished" status), then the wait for the supervisor's stop. The exit code: 0; a Stopped is
    status "stopped" after `on_stopped()`, exit 0 if the stop was asked for (signal, control stop)
    and 1 otherwise (parent gone, a wait ran out); any other exception is status "error", exit 1.
    `on_close()` and `node.close()` run in every case."""
    code = 0
    try:
        detail = work()
        node.publish("status", {"state": "finished", "detail": detail})
        try:
            node.wait_control("stop", 60.0)
        except Stopped:
            pass
    except Stopped as e:
        try:
            if on_stopped is not None:
                on_stopped()
            node.publish("status", {"state": "stopped", "detail": str(e)})
        except Exception:  # the session may already be gone; shutting down anyway
            pass
        code = 0 if (stop.is_set() or node.stop_cmd) else 1
        if code:  # never silently: the reason goes to the process's log
            print(f"stopped without being asked: {e}", file=sys.stderr, flush=True)
    except ConfigError as e:  # the run's setup asks for what this process cannot build (a plug-in not installed here): one line
        try:
            node.publish("status", {"state": "error", "detail": f"{type(e).__name__}: {e}"})
        except Exception:
            pass
        print(f"error: {e}", file=sys.stderr, flush=True)
        code = 2
    except Exception as e:  # report to the supervisor, then fail
        try:
            node.publish("status", {"state": "error", "detail": f"{type(e).__name__}: {e}"})
        except Exception:
            pass
        traceback.print_exc()
        code = 1
    finally:
        if on_close is not None:
            on_close()
        node.close()
    return code
