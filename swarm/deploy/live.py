"""What the supervisor has received of a run so far: statuses, iteration metrics, finals, the sim's
state and final, the proxy's counters, what it rejected. The progress view and the outputs read it."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from swarm.recorder.iteration import MetricsRecord

__all__ = ["LiveRun"]


@dataclass
class LiveRun:
    n: int  # agents in the run
    status: dict[str, str] = field(default_factory=dict)  # who -> NodeState
    roster: set[str] = field(default_factory=set)
    ever: set[str] = field(default_factory=set)  # everyone who was ever on the roster
    metrics: dict[int, dict[int, MetricsRecord]] = field(default_factory=lambda: defaultdict(dict))  # agent -> t -> record
    finals: dict[int, dict] = field(default_factory=dict)
    period_choice: dict | None = None  # --period-ms auto: how the period was chosen (swarm.deploy.period.PeriodChoice)
    period_changes: list = field(default_factory=list)  # lock-step MPC: periods lengthened while running (swarm.deploy.adapt)
    warmups: dict[str, list[float]] = field(default_factory=dict)  # agent -> its warm-up iterations (ms), --period-ms auto
    proxy_stats: dict = field(default_factory=dict)  # merged over the proxy's incarnations
    proxy_stats_by_inc: dict[tuple[str, int], dict] = field(default_factory=dict)  # (proxy or shard, incarnation)
    decisions: int = 0  # delay decisions the proxy published (only with --log-decisions)
    dropped_decisions: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    sim_state: dict | None = None  # MPC: the newest sim state
    sim_final: dict | None = None
    state_msgs: int = 0

    def agents_present(self) -> list[int]:
        """Agents on the roster that have spoken (a sealed status): anyone can declare a liveliness
        token, so a token alone is no agent."""
        return sorted(int(w) for w in self.roster if w.isdigit() and w in self.status)

    @property
    def step(self) -> int | None:
        return (self.sim_state or {}).get("step")

    def iteration_done(self) -> int:
        """Iterations every agent has reported."""
        if not self.metrics:
            return 0
        return min((max(m) + 1 if m else 0) for m in (self.metrics.get(i, {}) for i in range(self.n)))

    def residual_at(self, t: int) -> float:
        vals = [m[t].primal for m in self.metrics.values() if t in m]
        return float(np.sqrt(np.sum(np.square(vals)))) if vals else float("nan")
