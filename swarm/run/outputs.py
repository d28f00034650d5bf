"""The files a run writes: summary.json and trajectories.npz (docs/outputs.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["write_outputs"]


def write_outputs(out: Path, result) -> tuple[Path, Path]:
    """summary.json and trajectories.npz in the format of docs/architecture.md §7."""
    out.mkdir(parents=True, exist_ok=True)
    sp = out / "summary.json"
    sp.write_text(json.dumps(result.summary, indent=2))
    tp = out / "trajectories.npz"
    m = result.problem.model
    np.savez(
        tp,
        x=result.x,
        u=result.u,
        dt=m.dt,
        r_min=result.problem.r_min,
        u_max=m.u_max,
        model=m.name,
        goals=result.problem.goals,
    )
    return sp, tp
