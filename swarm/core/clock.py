"""Time as the processes of a run see it: a clock that says now (the wall's, or a virtual one that
tests advance by hand) and the run's iteration clock (epoch and period: counter and phase times)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

__all__ = ["Clock", "RunClock", "VirtualClock", "WallClock"]


class Clock(Protocol):
    def now_ns(self) -> int:
        """Nanoseconds since the Unix epoch (or since the start of a virtual run)."""
        ...


class WallClock:
    def now_ns(self) -> int:
        return time.time_ns()


class VirtualClock:
    """A clock that only moves when told to: a run of several nodes in one thread, in no time."""

    def __init__(self, start_ns: int = 0) -> None:
        self.t = int(start_ns)

    def now_ns(self) -> int:
        return self.t

    def advance_to(self, t_ns: int) -> None:
        self.t = max(self.t, int(t_ns))


@dataclass(frozen=True)
class RunClock:
    """A run's iteration clock: iteration t spans [epoch + t T, epoch + (t+1) T)."""

    epoch_ns: int
    period_ns: int

    def counter(self, now_ns: int) -> int:
        return math.floor((now_ns - self.epoch_ns) / self.period_ns)

    def at(self, t: int, frac: float = 0.0) -> int:
        return self.epoch_ns + int(round((t + frac) * self.period_ns))
