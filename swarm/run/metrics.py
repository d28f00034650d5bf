"""Success, safety and cost of a set of trajectories, judged the same way for every method."""

from __future__ import annotations

import numpy as np

__all__ = ["evaluate_trajectories", "pairwise_min_distance", "staleness_stats"]


def pairwise_min_distance(p: np.ndarray) -> np.ndarray:
    """(N, N) smallest distance of every pair over the knots and the straight segments between them.

    p: (N, K+1, d) positions. The relative position moves linearly on each segment, so the
    minimum on a segment is at the clipped projection of the origin.
    """
    N = p.shape[0]
    D = p[:, None, :, :] - p[None, :, :, :]  # (N, N, K+1, d)
    a = D[:, :, :-1]
    e = D[:, :, 1:] - a
    ee = np.sum(e * e, axis=-1)
    s = np.where(ee > 1e-18, np.clip(-np.sum(a * e, axis=-1) / np.maximum(ee, 1e-18), 0.0, 1.0), 0.0)
    seg = np.linalg.norm(a + s[..., None] * e, axis=-1)
    knots = np.linalg.norm(D, axis=-1)
    out = np.minimum(seg.min(axis=-1), knots.min(axis=-1))
    out[np.arange(N), np.arange(N)] = np.inf
    return out


def evaluate_trajectories(
    x: np.ndarray, u: np.ndarray, goals: np.ndarray, pos_idx: tuple[int, ...], r_min: float, costs: list, goal_tol: float = 0.1
) -> dict:
    """Goal errors (position at the last knot), collisions (pairs closer than r_min), cost, success."""
    pos = np.array(pos_idx)
    p = x[:, :, pos]
    goal_err = np.linalg.norm(p[:, -1] - goals[:, pos], axis=1)
    dmin = pairwise_min_distance(p)
    iu = np.triu_indices(len(x), 1)
    pair_d = dmin[iu]
    collisions = int(np.sum(pair_d < r_min))
    finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(u)))
    cost = float(sum(c.value(x[i], u[i]) for i, c in enumerate(costs))) if finite else float("nan")
    return {
        "success": bool(finite and collisions == 0 and np.all(goal_err <= goal_tol)),
        "collisions": collisions,
        "min_separation": float(pair_d.min()) if len(pair_d) else float("inf"),
        "goal_errors": [float(v) for v in goal_err],
        "cost": cost,
    }


def staleness_stats(values: list[int], d_max: int | None = None) -> dict:
    """Mean, p95, max and histogram of the staleness of the consumed messages. With the proxy's
    largest delay `d_max`: how many exceed it (`beyond_d_max`, and their share): the proxy never
    delays more, so these come from the runtime (an agent late for its period) or from drops."""
    v = np.asarray(values, dtype=int)
    extra = {} if d_max is None else {"beyond_d_max": int((v > d_max).sum()), "beyond_d_max_share": float((v > d_max).mean()) if v.size else 0.0}
    if v.size == 0:
        return {"mean": 0.0, "p95": 0.0, "max": 0, "histogram": {}, **extra}
    hist = {str(int(k)): int(c) for k, c in zip(*np.unique(v, return_counts=True))}
    return {"mean": float(v.mean()), "p95": float(np.percentile(v, 95)), "max": int(v.max()), "histogram": hist, **extra}
