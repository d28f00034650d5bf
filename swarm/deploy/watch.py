"""The supervisor's event loop: child exits (restart, loss or failure), roster changes, reports,
the sim's state; with `--on-agent-loss continue`, losses and rejoins. Raises `TreeFailure` when
the run cannot go on and `Interrupted` on a signal."""

from __future__ import annotations

import os
import queue
import time
import traceback
from pathlib import Path

from swarm.core.keys import PROXY, RECORDER, SIM
from swarm.core.lifecycle import ShutdownFlag
from swarm.core.wire import outside_window
from swarm.deploy.events import Crashed, Decision, NodeState, Rejected, Report, RosterChange, SimState
from swarm.deploy.live import LiveRun
from swarm.deploy.progress import ProgressView
from swarm.deploy.roster import AgentLoss
from swarm.deploy.tree import ProcessTree, describe_exit
from swarm.recorder.iteration import metrics_record
from swarm.recorder.log import merge_proxy_stats
from swarm.recorder.seqs import INCARNATION_SHIFT

__all__ = ["DONE", "Interrupted", "TreeFailure", "Watch", "crash_detail"]

DONE = (NodeState.FINISHED, NodeState.STOPPED)


class TreeFailure(Exception):
    """The run cannot go on. `detail` (summary.json's `failure_detail`): the process, and the
    exception and message it reported, or how it exited and the last lines of its log."""

    def __init__(self, reason: str, detail: dict | None = None) -> None:
        super().__init__(reason)
        self.detail = detail or {}


class Interrupted(Exception):
    pass


def crash_detail(e: BaseException, process: str) -> dict:
    """summary.json's failure_detail of an exception in `process` itself (a bug, not an input)."""
    return {"process": process, "pid": os.getpid(), "exception": type(e).__name__, "message": str(e),
            "traceback": traceback.format_exception(e)[-6:]}


class Watch:
    """Everything the supervisor reacts to while a run goes on."""

    def __init__(self, events: queue.Queue, live: LiveRun, tree: ProcessTree, loss: AgentLoss, view: ProgressView,
                 stop: ShutdownFlag, recordings: list[Path], out: Path, send_to) -> None:
        self.events, self.live, self.tree, self.loss, self.view = events, live, tree, loss, view
        self.stop, self.recordings, self.out = stop, recordings, out
        self._send_to = send_to  # send_to(cmd, agent): the setup or start, to one rejoining agent

    def pump(self, timeout_s: float) -> None:
        """Handle events for up to `timeout_s`; raises on child death, agent error or a signal."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.stop.is_set():
                raise Interrupted(f"signal {self.stop.signal}")
            self.check_children()
            left = deadline - time.monotonic()
            if left <= 0:
                return
            try:
                self.handle(self.events.get(timeout=min(left, 0.1)))
            except queue.Empty:
                pass
            if self.loss.rejoining:
                self.loss.serve(self.live.step, set((self.live.sim_state or {}).get("active", [])), self.live.status, self._send_to, print)

    def finished_cleanly(self, role: str, code: int) -> bool:
        """A child that exited 0 having done its part: an agent whose final plan arrived or that said
        it finished, the sim once its final is in. Not a failure, however early it left."""
        lv = self.live
        if code != 0:
            return False
        if role.startswith("agent-"):
            who = role.removeprefix("agent-")
            return who.isdigit() and (int(who) in lv.finals or lv.status.get(who) in DONE)
        return role == SIM and (lv.sim_final is not None or lv.status.get(SIM) in DONE)

    def check_children(self) -> None:
        for ex in self.tree.poll():
            c = ex.child
            if ex.code == 0 and not self.finished_cleanly(c.role, 0):
                self._drain(lambda: self.finished_cleanly(c.role, 0), 2.0)  # its last messages may still be in flight
            if self.finished_cleanly(c.role, ex.code):
                continue
            if c.role in (PROXY, RECORDER) and self.tree.can_restart(c.role):
                self._restart(c, ex)
            elif c.role.startswith("agent-") and self.loss.continues(c.role.removeprefix("agent-")):
                self._lost(c.role.removeprefix("agent-"), ex.what)
            else:
                raise TreeFailure(ex.what, {"process": c.role, "pid": c.pid, "exit": describe_exit(ex.code), "log_tail": ex.log_tail})

    def _drain(self, done, timeout_s: float) -> None:
        """Handle queued events (no child checks) until `done()` or `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while not done() and time.monotonic() < deadline:
            try:
                self.handle(self.events.get(timeout=0.05))
            except queue.Empty:
                pass

    def _restart(self, c, ex) -> None:
        """A dead proxy (agents iterate on stale data meanwhile; its incarnation goes into the seq upper
        bits) or recorder (the new one writes run.K.mcap; readers take the parts in order) is replaced."""
        k = self.tree.restarts.get(c.role, 0) + 1
        if c.role == PROXY:
            args = [a for i, a in enumerate(c.args) if a != "--incarnation" and (i == 0 or c.args[i - 1] != "--incarnation")] + ["--incarnation", str(k)]
            n = self.tree.restart(c, args, f"{PROXY}.{k}")
            self.view.say(f"restarted proxy: pid {c.pid} {describe_exit(ex.code)}; new pid {n.pid} (restart {k})")
        else:
            path = self.out / f"run.{k}.mcap"
            self.recordings.append(path)
            args = [str(path) if i > 0 and c.args[i - 1] == "--out" else a for i, a in enumerate(c.args)]  # its mode and live view kept
            n = self.tree.restart(c, args, f"{RECORDER}.{k}")
            self.view.say(f"restarted recorder: pid {c.pid} {describe_exit(ex.code)}; new pid {n.pid} (restart {k}) writing {path.name}")

    def _lost(self, who: str, cause: str) -> None:
        line = self.loss.agent_lost(who, cause, self.live.step, self.live.status, self.live.metrics)
        self.live.finals.pop(int(who), None)
        if line:
            print(line, flush=True)

    def _gone(self, who: str) -> None:
        """A liveliness token went: fatal unless the process is done or its loss is tolerated."""
        lv = self.live
        if who == SIM and who in self.loss.expected and lv.sim_final is None and lv.status.get(SIM) not in DONE:
            self.tree.wait_exit(SIM, 1.0)
            self.check_children()  # names the cause when the process is ours
            self._drain(lambda: lv.sim_final is not None or lv.status.get(SIM) in DONE, 2.0)  # its last words may be in flight
            if lv.sim_final is None and lv.status.get(SIM) not in DONE:
                raise TreeFailure("the sim left the roster before the run ended (liveliness token gone)")
        if who.isdigit() and int(who) not in lv.finals and lv.status.get(who) not in DONE:
            if self.loss.continues(who):
                self._lost(who, "liveliness token gone")
            elif who in self.loss.expected:
                self.tree.wait_exit(f"agent-{who}", 1.0)
                self.check_children()
                self._drain(lambda: int(who) in lv.finals or lv.status.get(who) in DONE, 2.0)
                if int(who) not in lv.finals and lv.status.get(who) not in DONE:
                    raise TreeFailure(f"agent {who} left the roster before finishing (liveliness token gone)")

    def handle(self, ev) -> None:
        lv = self.live
        match ev:
            case RosterChange(who, True):
                lv.roster.add(who)
                lv.ever.add(who)
                if who in self.loss.lost and self.loss.continues(who):
                    print(self.loss.agent_back(who, lv.step, lv.status), flush=True)
            case RosterChange(who, False):
                lv.roster.discard(who)
                self._gone(who)
            case Rejected(reason):
                lv.rejected[reason] += 1
            case Crashed(where, err):
                raise TreeFailure(f"the supervisor failed in {where}: {type(err).__name__}: {err}", crash_detail(err, "up"))
            case Decision(dropped):
                lv.decisions += 1
                lv.dropped_decisions += int(dropped)
            case SimState(p):
                # the sim's steps only go forward, one at a time, and only the sim's seal opens here
                # (swarm/core/seal.py): a state before the newest is no progress, one far ahead none either
                why = outside_window(p["step"], lv.step, behind=0) if lv.step is not None else None
                if why is not None:
                    lv.rejected[why] += 1
                    return
                lv.state_msgs += 1
                lv.sim_state = p
                self.view.update()
            case Report(src, env):
                self._report(str(src), env)

    def _report(self, who: str, env) -> None:
        lv, p = self.live, env.payload
        if env.kind == "status":
            if who in self.loss.lost and who not in self.loss.rejoining:
                return  # the last words of a life already counted as lost
            if "warmup_ms" in p and who.isdigit():
                lv.warmups[who] = list(p["warmup_ms"])
            try:
                lv.status[who] = NodeState(p["state"])
            except ValueError:  # a state no process reports: not the run's
                lv.rejected["status"] += 1
                return
            if p["state"] == NodeState.ERROR and self.loss.continues(who):
                self._lost(who, f"reported an error: {p.get('detail', '')}")
            elif p["state"] == NodeState.ERROR:
                exc, _, msg = str(p.get("detail", "")).partition(": ")
                raise TreeFailure(f"{'agent ' if who.isdigit() else ''}{who} reported an error: {p.get('detail', '')}",
                                  {"process": f"agent-{who}" if who.isdigit() else who, "exception": exc, "message": msg})
        elif env.kind == "metrics":
            lv.metrics[int(who)][p["t"]] = metrics_record(p)  # what the summaries read, not the whole payload
            self.view.update()
        elif env.kind == "final":
            lv.finals[int(who)] = p
        elif env.kind == "proxy_stats":
            lv.proxy_stats_by_inc[(who, env.seq >> INCARNATION_SHIFT)] = p
            lv.proxy_stats = merge_proxy_stats(lv.proxy_stats_by_inc)
        elif env.kind == "sim_final":
            lv.sim_final = p

    def wait_until(self, cond, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() >= deadline:
                raise TreeFailure(f"timed out after {timeout_s:.0f} s waiting for {what}")
            self.pump(0.1)

    def settle(self, done, min_s: float, max_s: float) -> None:
        """After the stop: handle the last messages for at least `min_s` and until `done()` (at
        most `max_s`); a child's exit is expected now, never a failure."""
        t_min, t_end = time.monotonic() + min_s, time.monotonic() + max_s
        while time.monotonic() < t_end and (time.monotonic() < t_min or not done()):
            try:
                self.handle(self.events.get(timeout=0.05))
            except (queue.Empty, TreeFailure):
                continue
