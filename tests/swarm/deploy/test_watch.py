"""The supervisor's judgement of its children: an agent that exits 0 having done its part is no
failure, even when its last messages are still queued; a crash or an error report is, with detail."""

from __future__ import annotations

import queue
from pathlib import Path
from types import SimpleNamespace

import pytest

from swarm.core.lifecycle import ShutdownFlag
from swarm.core.wire import Envelope
from swarm.deploy.events import Report
from swarm.deploy.live import LiveRun
from swarm.deploy.roster import AgentLoss
from swarm.deploy.tree import Exit
from swarm.deploy.watch import TreeFailure, Watch


class _Tree:
    """A process tree whose `poll` reports the exits it is given, once."""

    def __init__(self, exits: list[Exit]) -> None:
        self.exits = exits

    def poll(self) -> list[Exit]:
        out, self.exits = self.exits, []
        return out

    def can_restart(self, role: str) -> bool:
        return False


def _child(role: str, log: Path) -> SimpleNamespace:
    return SimpleNamespace(role=role, pid=4242, log=log, proc=None, args=[])


def _env(src, kind: str, payload: dict) -> Envelope:
    return Envelope(2, "r", src, "supervisor", 0, 1, 0, kind, payload)


def _watch(exits, events: queue.Queue) -> Watch:
    view = SimpleNamespace(update=lambda: None, say=print)
    return Watch(events, LiveRun(2), _Tree(exits), AgentLoss("abort"), view, ShutdownFlag(), [], Path("."), lambda *a: None)


def test_an_agent_that_exits_0_with_its_final_in_flight_is_not_a_failure(tmp_path):
    events: queue.Queue = queue.Queue()
    events.put(Report(0, _env(0, "final", {"x": [], "u": []})))  # arrives after the exit is seen
    w = _watch([Exit(_child("agent-0", tmp_path / "a.log"), 0)], events)
    w.check_children()  # no TreeFailure
    assert 0 in w.live.finals


def test_an_agent_that_exits_0_without_finishing_fails_the_run(tmp_path):
    w = _watch([Exit(_child("agent-1", tmp_path / "a.log"), 0)], queue.Queue())
    with pytest.raises(TreeFailure, match="agent-1 .* exited with code 0") as e:
        w.check_children()
    assert e.value.detail == {"process": "agent-1", "pid": 4242, "exit": "exited with code 0", "log_tail": []}


def test_a_crash_names_the_process_its_exit_and_its_log(tmp_path):
    log = tmp_path / "agent-1.log"
    log.write_text("Traceback (most recent call last):\n  File x\nValueError: bad shape\n")
    w = _watch([Exit(_child("agent-1", log), 1)], queue.Queue())
    with pytest.raises(TreeFailure) as e:
        w.check_children()
    d = e.value.detail
    assert d["process"] == "agent-1" and d["exit"] == "exited with code 1" and d["log_tail"][-1] == "ValueError: bad shape"


def test_an_error_report_gives_the_exception_and_its_message():
    events: queue.Queue = queue.Queue()
    w = _watch([], events)
    with pytest.raises(TreeFailure) as e:
        w.handle(Report(1, _env(1, "status", {"state": "error", "detail": "KeyError: 'x'"})))
    assert e.value.detail == {"process": "agent-1", "exception": "KeyError", "message": "'x'"}
