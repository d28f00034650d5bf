"""Adapting a lock-step MPC run's period while it runs: longer when the agents fall behind it,
shorter while they keep it and their measured work fits a shorter one.

Every iteration an agent misses its period adds staleness of its own, beyond the proxy's. In
lock-step mode the sim waits for every command, so a longer period costs wall time only; the
supervisor therefore lengthens it when lateness passes a threshold over a window of steps,
announces it, and sends it to the sim (which carries it in every state message from the next
step), the proxy (whose delays are counted in periods) and, through the sim's states, the
agents. The change is a control message, so it is in the recording. In `--realtime` mode the
period stays (the control period is the wall clock's) and lateness is only reported.

Shorter (with `cores`): when at most `shorten_below` of the window's agent-iterations were late,
the period moves down towards what the agents' own work needs: the p90 over the window's
iterations of their CPU time summed over agents, over the cores, divided by `global_at` (the
local solves of every agent must be done by the global phase), rounded up to 5 ms; at most by
`shrink` per change. A run starts at a period chosen with a 2x margin (swarm/deploy/period.py);
this takes the margin back when the run shows it is not needed. Quiet means at most
`shorten_below` of the window's agent-iterations late and as few of its solves cut at their
deadline (`--solve-by`: a cut solve keeps the solver's current iterate); the first window after a
shortening that is not quiet takes the period back to the last quiet one, for the rest of the run.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from swarm.core.errors import ConfigError

__all__ = ["PeriodAdapter", "PeriodChange"]


@dataclass(frozen=True)
class PeriodChange:
    step: int  # the last step whose lateness was counted; the new period holds from the sim's next step
    from_ns: int
    to_ns: int
    late: int  # agent-iterations late in the window
    of: int  # agent-iterations in the window
    capped: int = 0  # local solves of the window stopped at their deadline
    why: str = "behind"  # behind (too many late: longer), fits (the work fits a shorter one), back (a shortening taken back)

    def say(self) -> str:
        head = f"period {self.from_ns / 1e6:.0f} ms -> {self.to_ns / 1e6:.0f} ms after step {self.step}: "
        if self.why == "fits":
            return head + f"{self.late} of the last {self.of} agent-iterations missed it, {self.capped} solves were cut, and the agents' work fits the shorter one"
        if self.why == "back":
            return head + (f"back to the last period that kept up ({self.late} of the last {self.of} agent-iterations missed it, "
                           f"{self.capped} solves were cut at their deadline)")
        return head + f"{self.late} of the last {self.of} agent-iterations missed it (lock-step: a longer period costs wall time, not staleness)"

    def as_dict(self) -> dict:
        return {"step": self.step, "from_ms": self.from_ns / 1e6, "to_ms": self.to_ns / 1e6, "late": self.late, "of": self.of, "capped": self.capped}


@dataclass
class PeriodAdapter:
    """Watches the agents' iteration reports; `check` returns a change when one is due.

    Due when more than `threshold` of the agent-iterations of the last `window` complete steps
    were late, at most once per `window` steps, at most `max_changes` times; the new period is
    `factor` times the old, rounded up to 5 ms, at most `max_ns`."""

    period_ns: int
    iters_per_step: int
    window: int = 5
    threshold: float = 0.1
    factor: float = 1.5
    max_changes: int = 4
    max_ns: int = 60_000_000_000
    cores: int | None = None  # of the tree's machine; None: never shorter
    global_at: float = 0.7
    shorten_below: float = 0.005
    shrink: float = 0.8
    max_shorter: int = 6
    min_ns: int = 5_000_000
    changes: list[PeriodChange] = field(default_factory=list)
    _since: int = 0  # the step from which lateness counts (the last change's)
    _good: int | None = None  # the period before the last shortening, until the shorter one has kept quiet
    _settled: bool = False  # a shortening was taken back: the period shortens no more

    @classmethod
    def for_run(cls, period_ns: int, iters_per_step: int, phases) -> PeriodAdapter:
        """The adapter of a run on this machine: its cores, the run's global phase."""
        return cls(period_ns, iters_per_step, cores=os.cpu_count(), global_at=phases.global_at)

    def __post_init__(self) -> None:
        if self.period_ns <= 0 or self.iters_per_step < 1 or self.window < 1 or not 0 < self.threshold < 1 or self.factor <= 1:
            raise ConfigError("period adaptation", (self.period_ns, self.iters_per_step, self.window, self.threshold, self.factor), "period > 0, iterations >= 1, window >= 1, threshold in (0, 1), factor > 1")

    def check(self, metrics: dict, step: int | None) -> PeriodChange | None:
        """`metrics`: agent -> iteration -> record with `.late` (and `.cpu_ms`, `.capped`, for
        shortening); `step`: the sim's newest step."""
        if step is None:
            return None
        last = step - 1  # the newest step whose iterations are all reported (or never will be)
        first = last - self.window + 1
        if first < self._since:
            return None
        lo, hi = first * self.iters_per_step, (last + 1) * self.iters_per_step
        late = capped = of = 0
        work: dict[int, float] = {}  # iteration -> the agents' CPU summed (ms)
        measured = True  # every report of the window has its CPU and caps (an older agent's has not)
        for recs in metrics.values():
            for t, r in recs.items():
                if lo <= t < hi:
                    of += 1
                    late += int(r.late)
                    cpu, cap = getattr(r, "cpu_ms", None), getattr(r, "capped", None)
                    measured &= cpu is not None and cap is not None
                    capped += cap or 0
                    work[t] = work.get(t, 0.0) + (cpu or 0.0)
        if of == 0:
            return None
        longer = sum(1 for c in self.changes if c.to_ns > c.from_ns)
        quiet = late <= self.shorten_below * of and capped <= self.shorten_below * of
        if late > self.threshold * of:
            if longer >= self.max_changes:
                return None
            new, why = min(self.max_ns, _up5(self.period_ns * self.factor)), "behind"
        elif self._good is not None and not quiet:
            # the last shortening went too far (solves cut at their deadline, or late): back to
            # the last period that kept quiet, and no more shortening in this run
            new, why, self._good, self._settled = self._good, "back", None, True
        elif self.cores and measured and quiet and not self._settled and len(work) == hi - lo and len(self.changes) - longer < self.max_shorter:
            need = float(np.percentile(list(work.values()), 90)) / self.cores / self.global_at  # ms
            new = max(self.min_ns, _up5(need * 1e6), _up5(self.period_ns * self.shrink))
            if new > self.period_ns - 5_000_000:
                return None
            why, self._good = "fits", self.period_ns
        else:
            if quiet:
                self._good = None  # the shorter period kept quiet for a window: it is the good one now
            return None
        if new == self.period_ns:
            return None
        ch = PeriodChange(last, self.period_ns, new, late, of, capped, why)
        self.changes.append(ch)
        self.period_ns = new
        self._since = step + 1  # lateness under the old period does not count against the new one
        return ch


def _up5(ns: float) -> int:
    """`ns` rounded up to 5 ms (a hair of float error below a multiple stays on it)."""
    return int(math.ceil(ns / 5e6 - 1e-9) * 5e6)
