"""The proxy's decisions and hold queue, transport-free: every agent message gets the paper's
delay decision for its own (round, src, dst, iteration), is dropped, forwarded at once, or held
d periods; `due(now)` releases what is due, in order."""

from __future__ import annotations

import heapq
from dataclasses import dataclass

from bridge.delay import Decision, DelayConfig, DelayModel

__all__ = ["DelayQueue", "QueueStats"]


@dataclass
class QueueStats:
    received: int = 0
    forwarded: int = 0
    dropped: int = 0
    delayed: int = 0


class DelayQueue:
    def __init__(self, delay: DelayConfig, period_s: float) -> None:
        self.model = DelayModel(delay, record=False)
        self.period_s = period_s
        self.stats = QueueStats()
        self._heap: list[tuple[float, int, str, bytes]] = []
        self._n = 0

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, t_s: float, rnd: str, src: int, dst: int, it: int, target: str, data: bytes) -> Decision:
        """Decide about one message received at `t_s` (seconds, any monotonic clock) bound for
        `target`; returns the decision (a message to forward at once is due at `t_s`)."""
        self.stats.received += 1
        dec = self.model.decide(rnd, src, dst, it)
        if dec.dropped:
            self.stats.dropped += 1
            return dec
        if dec.delay:
            self.stats.delayed += 1
        self._n += 1
        heapq.heappush(self._heap, (t_s + dec.delay * self.period_s, self._n, target, data))
        return dec

    def next_due(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    def due(self, now_s: float) -> list[tuple[str, bytes]]:
        """Every held message due by `now_s`, in the order it became due (then arrived)."""
        out = []
        while self._heap and self._heap[0][0] <= now_s:
            _, _, target, data = heapq.heappop(self._heap)
            out.append((target, data))
            self.stats.forwarded += 1
        return out
