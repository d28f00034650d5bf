"""Lengthening a lock-step MPC run's period while it runs, when the agents fall behind it.

Every iteration an agent misses its period adds staleness of its own, beyond the proxy's. In
lock-step mode the sim waits for every command, so a longer period costs wall time only; the
supervisor therefore lengthens it when lateness passes a threshold over a window of steps,
announces it, and sends it to the sim (which carries it in every state message from the next
step), the proxy (whose delays are counted in periods) and, through the sim's states, the
agents. The change is a control message, so it is in the recording. In `--realtime` mode the
period stays (the control period is the wall clock's) and lateness is only reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from swarm.core.errors import ConfigError

__all__ = ["PeriodAdapter", "PeriodChange"]


@dataclass(frozen=True)
class PeriodChange:
    step: int  # the last step whose lateness was counted; the new period holds from the sim's next step
    from_ns: int
    to_ns: int
    late: int  # agent-iterations late in the window
    of: int  # agent-iterations in the window

    def say(self) -> str:
        return (f"period {self.from_ns / 1e6:.0f} ms -> {self.to_ns / 1e6:.0f} ms after step {self.step}: "
                f"{self.late} of the last {self.of} agent-iterations missed it (lock-step: a longer period costs wall time, not staleness)")

    def as_dict(self) -> dict:
        return {"step": self.step, "from_ms": self.from_ns / 1e6, "to_ms": self.to_ns / 1e6, "late": self.late, "of": self.of}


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
    changes: list[PeriodChange] = field(default_factory=list)
    _since: int = 0  # the step from which lateness counts (the last change's)

    def __post_init__(self) -> None:
        if self.period_ns <= 0 or self.iters_per_step < 1 or self.window < 1 or not 0 < self.threshold < 1 or self.factor <= 1:
            raise ConfigError("period adaptation", (self.period_ns, self.iters_per_step, self.window, self.threshold, self.factor), "period > 0, iterations >= 1, window >= 1, threshold in (0, 1), factor > 1")

    def check(self, metrics: dict, step: int | None) -> PeriodChange | None:
        """`metrics`: agent -> iteration -> record with `.late`; `step`: the sim's newest step."""
        if step is None or len(self.changes) >= self.max_changes:
            return None
        last = step - 1  # the newest step whose iterations are all reported (or never will be)
        first = last - self.window + 1
        if first < self._since:
            return None
        lo, hi = first * self.iters_per_step, (last + 1) * self.iters_per_step
        late = of = 0
        for recs in metrics.values():
            for t, r in recs.items():
                if lo <= t < hi:
                    of += 1
                    late += int(r.late)
        if of == 0 or late <= self.threshold * of:
            return None
        new = min(self.max_ns, int(math.ceil(self.period_ns * self.factor / 5e6) * 5e6))
        if new <= self.period_ns:
            return None
        ch = PeriodChange(last, self.period_ns, new, late, of)
        self.changes.append(ch)
        self.period_ns = new
        self._since = step + 1  # lateness under the old period does not count against the new one
        return ch
