"""Separation between robots (the judge of a collision: centres closer than r_min), and the log of
what the robots' safety filters did."""

from __future__ import annotations

import numpy as np

__all__ = ["SafetyLog", "separation"]


def separation(states: np.ndarray, pos, r_min: float) -> tuple[float, set[tuple[int, int]]]:
    """Smallest centre distance and the pairs closer than r_min (a collision either way)."""
    n = len(states)
    pos = list(pos)
    d = np.linalg.norm(states[:, None, pos] - states[None, :, pos], axis=-1)
    d[np.arange(n), np.arange(n)] = np.inf
    return float(d.min()), {(int(a), int(b)) for a, b in zip(*np.nonzero(d < r_min)) if a < b}


class SafetyLog:
    """What the robots' safety filters did, step by step (the sim logs what each command says)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.rows: list[tuple[int, int, str, float, float]] = []  # step, robot, mode, delta, ms

    def add(self, step: int, robot: int, outcome) -> None:
        self.rows.append((int(step), int(robot), str(outcome.mode), float(outcome.delta), float(outcome.ms)))

    def recent_interventions(self, step: int, window: int) -> np.ndarray:
        """Per robot: steps of the last `window` (before `step`) whose command the filter changed."""
        out = np.zeros(self.n, dtype=int)
        for s, i, mode, _, _ in self.rows:
            if s >= step - window and mode != "pass":
                out[i] += 1
        return out

    def summary(self, deadlocked: list[int]) -> dict:
        """summary.json's `safety`: filtered robot-steps, interventions (changed by the QP or braked)
        in all and per robot, how much they changed the command, the filter's time, deadlocks."""
        by = np.zeros(self.n, dtype=int)
        brakes = 0
        deltas, ms = [], []
        for _, i, mode, d, t in self.rows:
            ms.append(t)
            if mode != "pass":
                by[i] += 1
                deltas.append(d)
                brakes += int(mode == "brake")
        return {
            "filtered": len(self.rows),
            "interventions": int(by.sum()),
            "brakes": brakes,
            "interventions_by_robot": by.tolist(),
            "delta_mean": float(np.mean(deltas)) if deltas else 0.0,
            "delta_max": float(np.max(deltas)) if deltas else 0.0,
            "ms_median": float(np.median(ms)) if ms else None,
            "ms_p99": float(np.percentile(ms, 99)) if ms else None,
            "deadlocks": len(deadlocked),
            "deadlocked": list(deadlocked),
        }
