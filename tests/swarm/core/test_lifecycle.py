"""The waiting loop of every node process (swarm/core/lifecycle.InboxLoop): a stop is seen even
when the condition waited for already holds."""

from __future__ import annotations

import queue
import time

import pytest

from swarm.core.lifecycle import InboxLoop, ShutdownFlag, Stopped, guarded


class Loop(InboxLoop):
    def __init__(self) -> None:
        self.inbox = queue.Queue()
        self.stop = ShutdownFlag(install=False)
        self.stop_cmd = False
        self.parent_pid = None
        self.seen: list = []

    def _handle(self, item, control) -> None:
        if item == "stop":
            self.stop_cmd = True
        self.seen.append(item)


def test_a_condition_that_holds_returns_at_once():
    loop = Loop()
    loop.inbox.put("state")
    assert loop.pump(time.time_ns() + 10**9, lambda: bool(loop.seen)) is True
    assert loop.seen == ["state"]


def test_a_stop_control_ends_the_wait_even_when_the_condition_holds():
    # a sim whose agents are all gone awaits no command: its condition always holds, and it
    # must still stop when told (it once stepped on to the time limit of an interrupted run)
    loop = Loop()
    loop.inbox.put("stop")
    with pytest.raises(Stopped, match="stop requested"):
        loop.pump(time.time_ns() + 10**9, lambda: True)


def test_the_shutdown_flag_ends_the_wait_even_when_the_condition_holds():
    loop = Loop()
    loop.stop.set()
    with pytest.raises(Stopped):
        loop.pump(time.time_ns() + 10**9, lambda: True)


def test_a_callback_that_raises_ends_the_nodes_wait_with_its_error():
    """A bug in a transport callback (not a bad message) is raised on the node's own thread, so the
    node ends and reports it, rather than Zenoh's thread dropping messages in silence."""
    node = Loop()

    def on_sample(key, data):
        raise KeyError("a bug")

    cb = guarded(on_sample, node.inbox)
    cb("swarm/r/in/0/1/lg", b"x")  # on the transport's thread: nothing raises there
    with pytest.raises(RuntimeError, match="on_sample failed: KeyError"):
        node.pump(time.time_ns() + 10**9)
