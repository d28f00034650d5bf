"""An agent's iterations on a run clock, transport-free: what is due at each moment of a period.

Iteration t starts at epoch + t T: the local update. The global update follows once every fresh
copy is in, at the latest at `global_at` T; the dual update once every fresh z is in, at the
latest at `dual_at` T. An agent whose iteration overruns its period really is late: it skips to
the current counter. `PhaseScheduler.advance()` does what is due and says when it next needs
to run; `deliver` hands it a message. The agent process drives it on the wall clock, tests on a
virtual one (several agents in one thread, in no time).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

from swarm.core.clock import RunClock
from swarm.core.errors import ConfigError
from swarm.core.keys import ROUND_GL, ROUND_LG

__all__ = ["PHASE_ORDER", "USED_IN", "Phase", "Phases", "IterationReport", "PhaseScheduler", "rounds_used_in"]


@dataclass(frozen=True)
class Phases:
    """Deadlines inside one period, as fractions of T: the global update starts at the latest
    at `global_at`, the dual update at `dual_at` (earlier when every fresh message is in).
    `solve_by`: the local solves stop at this fraction with the solver's current iterate
    (an inexact local step, counted as capped), so that a slow solve does not make its
    agent late; None lets every solve run to convergence, however long it takes."""

    global_at: float = 0.7
    dual_at: float = 0.9
    solve_by: float | None = None

    def __post_init__(self) -> None:
        if not (0.0 < self.global_at < self.dual_at < 1.0):
            raise ConfigError("phases", (self.global_at, self.dual_at), "0 < global_at < dual_at < 1")
        if self.solve_by is not None and not (0.0 < self.solve_by <= self.global_at):
            raise ConfigError("solve_by", self.solve_by, f"a fraction of the period in (0, global_at = {self.global_at}], or None")

    def as_list(self) -> list[float]:
        return [self.global_at, self.dual_at] + ([self.solve_by] if self.solve_by is not None else [])


@dataclass
class IterationReport:
    """What one iteration measured, for the metrics message."""

    t: int
    stats: object  # the agent's IterationStats
    stale_gl_src: list[int]
    stale_lg_src: list[int]
    compute_ms: float  # local + global + dual update
    comm_ms: float  # transport the agent waited on: to the last fresh message of each round
    wait_ms: float  # waiting for messages or the phase deadline
    late: bool  # the iteration overran the period
    skipped: int  # iterations skipped because this one overran
    cpu_ms: float = 0.0  # the agent process's CPU time over the iteration (all its threads), not wall

    def payload(self, sent: int, received: int) -> dict:
        """The `metrics` message of this iteration (swarm/core/wire.py schema), with the agent's
        message counts so far."""
        st = self.stats
        return {
            "t": self.t, "primal": st.primal, "dual": st.dual,
            "stale_gl": st.stale_gl, "stale_gl_src": self.stale_gl_src, "stale_lg": st.stale_lg, "stale_lg_src": self.stale_lg_src,
            "solve_ms": st.solve_ms, "rho": st.rho, "compute_ms": self.compute_ms, "comm_ms": self.comm_ms, "wait_ms": self.wait_ms,
            "late": self.late, "skipped": self.skipped, "sent": sent, "received": received, "cpu_ms": self.cpu_ms,
            "capped": st.capped,
        }


class Phase(Enum):
    LOCAL = "local"
    GLOBAL = "global"
    DUAL = "dual"


# The one table of both runtimes (the in-process engine and this scheduler): the order of the
# phases within an iteration, and the phase of iteration t that uses a message of iteration t of
# each round: a copy (lg) is used by the global update, a consensus (gl) by the dual update. A
# message is handed to its receiver just before that phase, never earlier: an early plan would
# otherwise enter the receiver's local update of the same iteration (the divergence fbc09ac mended).
PHASE_ORDER = (Phase.LOCAL, Phase.GLOBAL, Phase.DUAL)
USED_IN = {ROUND_LG: Phase.GLOBAL, ROUND_GL: Phase.DUAL}
_ORDER = {p: k for k, p in enumerate(PHASE_ORDER)}
_USED_IN = {rnd: _ORDER[p] for rnd, p in USED_IN.items()}


def rounds_used_in(phase: Phase) -> tuple[str, ...]:
    """The rounds whose messages of iteration t are handed over just before `phase` of t."""
    return tuple(rnd for rnd, p in USED_IN.items() if p is phase)


@dataclass
class PhaseScheduler:
    """Iterations t_first .. t_end-1 of `agent` (an ADMMAgent or FCAgent) on `clock`."""

    agent: object
    clock: RunClock
    phases: Phases
    t_end: int
    t: int
    now: Callable[[], int]  # the clock's now (ns): read again after every phase
    send: Callable[[list], None]  # the messages of a phase, to their destinations
    report: Callable[[IterationReport], None]
    dead: set[int] = field(default_factory=set)  # peers whose token went: never waited for
    done: int = 0
    late: int = 0
    late_messages: int = 0  # arrived after the phase of their own iteration that uses them

    def __post_init__(self) -> None:
        a = self.agent
        self._lg_src, self._gl_src = a.stale_sources(ROUND_LG), a.stale_sources(ROUND_GL)
        self._phase = Phase.LOCAL
        self._arrival: dict[str, tuple[int, int]] = {}  # round -> (recv, sent) of the newest fresh message
        self._compute = 0.0
        self._wait_ns = 0
        self._since = 0  # when the current wait began (clock ns)
        self._early: list[tuple] = []  # (msg, recv, sent) of a phase this agent has not reached

    @property
    def finished(self) -> bool:
        return self.t >= self.t_end

    def ready(self) -> bool:
        """The current phase may run before its deadline: every fresh message it waits for is in."""
        if self._phase is Phase.GLOBAL:
            return self.agent.fresh(ROUND_LG, self.t, self.dead)
        if self._phase is Phase.DUAL:
            return self.agent.fresh(ROUND_GL, self.t, self.dead)
        return False

    def deliver(self, msg, recv_ns: int, sent_ns: int) -> None:
        if self._progress() < (msg.it, _USED_IN[msg.round]):
            # from a peer ahead of this agent (its phase came first, or this one is slow to be
            # scheduled): it waits for the phase of its iteration that uses it, as in the
            # in-process engine, where a message of iteration t is never seen by an update of t
            # that comes before it (an early plan would otherwise enter this agent's local update)
            self._early.append((msg, recv_ns, sent_ns))
            return
        if self._phase is not Phase.LOCAL and msg.it >= self.t:
            self._arrival[msg.round] = (recv_ns, sent_ns)
        if self.agent.receive(msg) and self._progress() > (msg.it, _USED_IN[msg.round]):
            # taken in after the phase of iteration msg.it that was to use it: it is staler than
            # at zero delay (a proxy delay of d iterations counts here too, by design)
            self.late_messages += 1

    def _progress(self) -> tuple[int, int]:
        """Where this agent is: (iteration, phase), the phase's index in _ORDER."""
        return self.t, _ORDER[self._phase]

    def _enter(self, phase: Phase) -> None:
        """Move to `phase`; the messages that waited for it are delivered now."""
        self._phase = phase
        early, self._early = self._early, []
        for m in early:
            self.deliver(*m)

    def _comm_ms(self, rnd: str, wait_start_ns: int) -> float:
        """Transport time waited on: from max(sent, wait start) to the arrival of the round's last
        fresh message. Zero if everything was in before the wait began."""
        v = self._arrival.get(rnd)
        if v is None or v[0] <= wait_start_ns:
            return 0.0
        return (v[0] - max(v[1], wait_start_ns)) / 1e6

    def _timed(self, fn):
        w = time.perf_counter()
        out = fn()
        self._compute += time.perf_counter() - w
        return out

    def advance(self) -> int | None:
        """Do what is due now; the time (ns) it next needs to run, or None when it is done."""
        a, clock, ph = self.agent, self.clock, self.phases
        while not self.finished:
            t = self.t
            now_ns = self.now()
            if self._phase is Phase.LOCAL:
                start = clock.at(t)
                if now_ns < start:
                    return start
                self._arrival.clear()
                self._compute, self._wait_ns = 0.0, 0
                self._cpu0 = time.process_time()  # the process's CPU (every thread: transport callbacks too) over the iteration
                if ph.solve_by is not None:  # the local solves end by this point of the period
                    a.set_deadline(time.perf_counter() + (clock.at(t, ph.solve_by) - now_ns) / 1e9)
                self.send(self._timed(lambda: a.local_update(t)))
                self._since = now_ns
                self._enter(Phase.GLOBAL)
                self._lg_wait_start = now_ns
            elif self._phase is Phase.GLOBAL:
                due = clock.at(t, ph.global_at)
                if now_ns < due and not a.fresh(ROUND_LG, t, self.dead):
                    return due
                self._wait_ns += now_ns - self._since
                self.send(self._timed(lambda: a.global_update(t)))
                self._since = now_ns
                self._enter(Phase.DUAL)
                self._gl_wait_start = now_ns
            else:
                due = clock.at(t, ph.dual_at)
                if now_ns < due and not a.fresh(ROUND_GL, t, self.dead):
                    return due
                self._wait_ns += now_ns - self._since
                self._timed(lambda: a.dual_update(t))
                st = a.end_iteration()
                self.done += 1
                late = now_ns > clock.at(t + 1)
                self.late += int(late)
                t_next = max(t + 1, clock.counter(now_ns))
                self.report(IterationReport(
                    t, st, self._gl_src, self._lg_src, 1e3 * self._compute,
                    self._comm_ms(ROUND_LG, self._lg_wait_start) + self._comm_ms(ROUND_GL, self._gl_wait_start),
                    self._wait_ns / 1e6, late, t_next - t - 1, 1e3 * (time.process_time() - self._cpu0),
                ))
                self.t = t_next
                self._enter(Phase.LOCAL)
        return None
