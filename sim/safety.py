"""Separation between robots: the judge of a collision (centres closer than r_min)."""

from __future__ import annotations

import numpy as np

__all__ = ["separation"]


def separation(states: np.ndarray, pos, r_min: float) -> tuple[float, set[tuple[int, int]]]:
    """Smallest centre distance and the pairs closer than r_min (a collision either way)."""
    n = len(states)
    pos = list(pos)
    d = np.linalg.norm(states[:, None, pos] - states[None, :, pos], axis=-1)
    d[np.arange(n), np.arange(n)] = np.inf
    return float(d.min()), {(int(a), int(b)) for a, b in zip(*np.nonzero(d < r_min)) if a < b}
