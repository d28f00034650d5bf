"""The processes of a deployed run: spawn, watch, restart what may be restarted, reap.

Every child is a fresh interpreter (`python -m <module> --connect ... --run ...`), never a
fork after `zenoh.open`; its output goes to `<out>/logs/<role>.log`. The proxy and the
recorder are restarted up to `MAX_RESTARTS` times each; any other unexpected exit is the
caller's to judge (`poll` reports it).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from swarm.core.seal import KEY_ENV

__all__ = ["MAX_RESTARTS", "REPO_ROOT", "Child", "ChildState", "Exit", "ProcessTree", "describe_exit"]

MAX_RESTARTS = 3  # of the proxy, and of the recorder, in one run; one that keeps dying is a tree failure
REPO_ROOT = Path(__file__).resolve().parents[2]


class ChildState(Enum):
    RUNNING = "running"
    EXPECTED_EXIT = "expected exit"  # told to stop, or replaced: its exit is no failure
    REPLACED = "replaced"


@dataclass
class Child:
    role: str
    proc: subprocess.Popen
    log: Path
    module: str
    args: list[str] = field(default_factory=list)
    state: ChildState = ChildState.RUNNING

    @property
    def pid(self) -> int:
        return self.proc.pid


@dataclass(frozen=True)
class Exit:
    """A child that exited without being told to: its role, how, the last lines of its log."""

    child: Child
    code: int

    @property
    def log_tail(self) -> list[str]:
        return _tail(self.child.log, 12).split(" | ") if self.code != 0 else []

    @property
    def what(self) -> str:
        tail = _tail(self.child.log)
        return f"{self.child.role} (pid {self.child.pid}) {describe_exit(self.code)}" + (f": {tail}" if tail and self.code > 0 else "")


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


def _tail(path: Path, n: int = 5) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(lines[-n:])


class ProcessTree:
    """The children of one run, by role (one process per role; a restart replaces it)."""

    def __init__(self, run: str, log_dir: Path, connect: str) -> None:
        self.run, self.log_dir, self.connect = run, log_dir, connect
        self.children: dict[str, Child] = {}
        self.restarts: dict[str, int] = {}
        self.credentials = None  # a secure run's SecureSetup: (connect endpoint, per-role credentials file)
        self.run_key = None  # swarm.core.seal.RunKey: every child seals its messages with it
        self.cpu_at_end: dict[str, float] = {}  # CPU seconds by role when the run's work ended (note_cpu)

    def spawn(self, role: str, module: str, args: list[str], log_name: str | None = None) -> Child:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = self.log_dir / f"{log_name or role}.log"
        env = dict(os.environ)
        # one BLAS thread per process: N agents already share the cores, and idle OpenBLAS
        # workers spin-wait, which costs the solves several times their CPU time
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")
        env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        if self.run_key is not None:  # in the environment, not the command line (ps shows that to everyone)
            env[KEY_ENV] = self.run_key.hex
        sec = self.credentials
        connect, creds = (self.connect, []) if sec is None else (sec.connect, ["--credentials", str(sec.credentials(role))])
        cmd = [sys.executable, "-m", module, "--connect", connect, "--run", self.run, "--parent-pid", str(os.getpid()), *creds, *args]
        with open(log, "wb") as fh:
            # the user's working directory, as the supervisor's: a relative --out (the default
            # recordings/<run>) names the same folder for every process
            # its own process group: a Ctrl-C in the terminal reaches the supervisor only, which then
            # stops the tree in order (agents' finals recorded before the recorder ends); each
            # child still ends on its own when the supervisor is gone (parent_alive)
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env, process_group=0)
        c = Child(role, proc, log, module, list(args))
        self.children[role] = c
        return c

    def restart(self, c: Child, args: list[str], log_name: str) -> Child:
        """Replace child `c` (its role) by a new process with `args`; counts the restart."""
        c.state = ChildState.REPLACED
        self.restarts[c.role] = self.restarts.get(c.role, 0) + 1
        return self.spawn(c.role, c.module, args, log_name=log_name)

    def can_restart(self, role: str) -> bool:
        return self.restarts.get(role, 0) < MAX_RESTARTS

    def poll(self) -> list[Exit]:
        """Children that exited although nobody told them to (each reported once)."""
        out = []
        for c in list(self.children.values()):
            rc = c.proc.poll()
            if rc is not None and c.state is ChildState.RUNNING:
                c.state = ChildState.EXPECTED_EXIT  # reported now: judged by the caller
                out.append(Exit(c, rc))
        return out

    def wait_exit(self, role: str, timeout_s: float) -> None:
        """Give a child a moment to exit (its liveliness token often goes first)."""
        c = self.children.get(role)
        if c is not None:
            try:
                c.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                pass

    def expect_exits(self) -> None:
        for c in self.children.values():
            if c.state is ChildState.RUNNING:
                c.state = ChildState.EXPECTED_EXIT

    def note_cpu(self) -> None:
        """Keep each process's CPU seconds (user + system, all threads) as the run's work ends,
        before any is told to stop: the agents', and the runtime's own (proxy, recorder, sim, and
        this supervisor with its embedded router). Linux /proc; elsewhere only this process's."""
        t = os.times()
        out = {"supervisor": t.user + t.system}
        tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        for r, c in self.children.items():
            try:
                f = Path(f"/proc/{c.pid}/stat").read_text().rsplit(")", 1)[1].split()
                out[r] = (int(f[11]) + int(f[12])) / tick  # utime, stime (fields 14, 15)
            except (OSError, IndexError, ValueError):
                continue  # gone, or no /proc
        self.cpu_at_end = out

    def pids(self) -> dict[str, int]:
        return {r: c.pid for r, c in self.children.items()}

    def pids_line(self, lost: dict[str, str] | None = None) -> str:
        """`pids: role=pid, ...  (supervisor/router PID)`, a lost agent as `agent-K=lost (pid)` or,
        back from elsewhere, `agent-K=remote (was pid)`; the restarts said."""
        lost = lost or {}
        parts = []
        for r, c in self.children.items():
            who = r.removeprefix("agent-")
            parts.append(f"{r}={lost[who]} ({'was ' if lost[who] == 'remote' else ''}pid {c.pid})" if who in lost else f"{r}={c.pid}")
        again = ", ".join(f"{r} {k}x" for r, k in self.restarts.items())
        return "pids: " + ", ".join(parts) + f"  (supervisor/router {os.getpid()})" + (f"; restarted: {again}" if again else "")

    def reap(self, children: list[Child], grace_s: float) -> None:
        """Wait `grace_s` for them to exit, then SIGTERM, then SIGKILL what is left."""
        deadline = time.monotonic() + grace_s
        for c in children:
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        alive = [c for c in children if c.proc.poll() is None]
        for c in alive:
            c.proc.terminate()
        deadline = time.monotonic() + 0.7
        for c in alive:
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait(timeout=2.0)

    def drain(self, c: Child, path: Path, idle_s: float = 10.0, limit_s: float = 600.0) -> None:
        """Let a writer (the recorder) finish what it has queued: waited for as long as `path`
        grows (up to `limit_s`); one that makes no progress for `idle_s` is stopped."""
        size = lambda: path.stat().st_size if path.exists() else -1
        last, t_last, t_end = size(), time.monotonic(), time.monotonic() + limit_s
        while c.proc.poll() is None and time.monotonic() < t_end:
            try:
                c.proc.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                pass
            now_size = size()
            if now_size != last:
                last, t_last = now_size, time.monotonic()
            elif time.monotonic() - t_last > idle_s:
                break
        if c.proc.poll() is None:
            self.reap([c], grace_s=0.0)  # SIGTERM: it writes what already arrived and finishes
