"""The phase scheduler's handling of a message against the receiver's progress, on a virtual clock.

A message of iteration t reaches the agent no earlier than the in-process engine would hand it
over (a copy after the local update of t, a consensus after the global update of t), however early
it arrives: a peer ahead of a slow agent must not change what that agent computes. One taken in
after the phase of its own iteration that uses it is counted as late.
"""

from __future__ import annotations

from dataclasses import dataclass

from agent.messages import ConsensusMsg, CopyMsg, PlanMsg
from agent.schedule import Phases, PhaseScheduler
from swarm.core.clock import RunClock, VirtualClock

T = 100_000_000  # 100 ms


@dataclass
class _Stats:
    primal: float = 0.0
    dual: float = 0.0


class _Recorder:
    """An agent that logs every call in order; every message it is given is taken in."""

    def __init__(self) -> None:
        self.log: list[tuple] = []

    def local_update(self, t):
        self.log.append(("local", t))
        return []

    def global_update(self, t):
        self.log.append(("global", t))
        return []

    def dual_update(self, t):
        self.log.append(("dual", t))

    def end_iteration(self):
        return _Stats()

    def receive(self, msg) -> bool:
        self.log.append((type(msg).__name__, msg.it))
        return True

    def fresh(self, rnd, t, dead=frozenset()) -> bool:
        return False  # every phase waits for its deadline: the test places each arrival in time

    def stale_sources(self, rnd):
        return []


def _sched(iterations: int = 2):
    clock = VirtualClock(0)
    agent = _Recorder()
    s = PhaseScheduler(agent, RunClock(0, T), Phases(), iterations, 0, clock.now_ns, lambda msgs: None, lambda r: None)
    return clock, agent, s


def _copy(it):
    return CopyMsg(1, 0, it, None, None, None, None, 0.1, 0.001)


def test_an_early_message_waits_for_the_phase_that_uses_it():
    clock, agent, s = _sched()
    # before this agent's local update of iteration 0 (it is slow to run): a peer's copy and plan
    # of 0, and its consensus of 0 (a peer that is a whole phase ahead)
    s.deliver(_copy(0), 0, 0)
    s.deliver(PlanMsg(1, 0, 0, None, None), 0, 0)
    s.deliver(ConsensusMsg(1, 0, 0, None, None), 0, 0)
    assert agent.log == []
    assert s.advance() == int(0.7 * T)  # local update done, waiting for the global deadline
    assert agent.log == [("local", 0), ("CopyMsg", 0), ("PlanMsg", 0)]
    clock.advance_to(int(0.7 * T))
    s.advance()
    assert agent.log[3:] == [("global", 0), ("ConsensusMsg", 0)]
    assert s.late_messages == 0


def test_a_message_after_the_phase_that_uses_it_is_counted_late():
    clock, agent, s = _sched()
    s.advance()
    s.deliver(_copy(0), 0, 0)  # in the global phase of 0: in time
    clock.advance_to(int(0.7 * T))
    s.advance()  # global update of 0 done: a copy of 0 now is late, a consensus of 0 is not
    s.deliver(_copy(0), 0, 0)
    s.deliver(ConsensusMsg(1, 0, 0, None, None), 0, 0)
    assert s.late_messages == 1
    clock.advance_to(int(1.0 * T))
    s.advance()  # iteration 1's local update: a consensus of 0 now is late
    s.deliver(ConsensusMsg(1, 0, 0, None, None), 0, 0)
    assert s.late_messages == 2
    # a message of a later iteration is early, never late, and waits
    s.deliver(_copy(1), 0, 0)
    s.deliver(ConsensusMsg(1, 0, 1, None, None), 0, 0)
    assert s.late_messages == 2 and agent.log[-1] == ("CopyMsg", 1)
