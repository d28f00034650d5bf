"""`--period-ms auto`: the iteration period chosen from what the agents measured on this machine.

After the setup, every agent runs `WARMUP_ITERATIONS` iterations alone (local, global and dual
update; agent/node.py `AgentNode.warmup`), all at once on the same cores as the run will, and
reports their wall times. The period must hold the slowest agent's iteration before the global
phase begins (at `global_at` of T), with a margin:

    T = MARGIN * max over agents of q90(its warm-up iterations after the first) / global_at

rounded up to STEP_MS and clamped to the schedule's range. The first iteration is left out: it
pays the one-off solver setup, which the run pays once, before its first period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.core.errors import ConfigError

__all__ = ["MARGIN", "STEP_MS", "WARMUP_ITERATIONS", "PeriodChoice", "choose_period"]

WARMUP_ITERATIONS = 8
MARGIN = 2.0  # 1.5 gave 90-130 ms here and 0.03-1.7 % late iterations, 1 collision in 8 idle seeds (docs/sweeps/up_auto.csv)
STEP_MS = 5.0
QUANTILE = 0.9


@dataclass(frozen=True)
class PeriodChoice:
    period_ms: float
    slowest_agent: str
    slowest_ms: float  # the slowest agent's q90 iteration (ms)
    median_ms: float  # the median iteration over all agents (ms)
    samples: int

    def describe(self, global_at: float) -> str:
        return (f"period auto: {self.period_ms:.0f} ms  (warm-up on this machine: {self.samples} iterations, median {self.median_ms:.1f} ms, "
                f"slowest agent {self.slowest_agent} q90 {self.slowest_ms:.1f} ms; x{MARGIN:g} margin / global phase at {global_at:g} T)")


def choose_period(warmups: dict[str, list[float]], global_at: float, lo_ms: float, hi_ms: float) -> PeriodChoice:
    """The period for per-agent warm-up times (ms). Raises ConfigError when no agent measured any."""
    q = {}
    for who, ms in warmups.items():
        body = [float(v) for v in ms[1:] if math.isfinite(v) and v >= 0] or [float(v) for v in ms[:1]]
        if body:
            q[who] = float(np.quantile(body, QUANTILE))
    if not q:
        raise ConfigError("--period-ms", "auto", "agents that report their warm-up times (none did); give --period-ms N")
    slowest = max(q, key=q.get)
    allv = [float(v) for ms in warmups.values() for v in ms[1:]] or [q[slowest]]
    t = MARGIN * q[slowest] / global_at
    t = min(max(math.ceil(t / STEP_MS) * STEP_MS, lo_ms), hi_ms)
    return PeriodChoice(float(t), slowest, q[slowest], float(np.median(allv)), sum(len(v) for v in warmups.values()))
