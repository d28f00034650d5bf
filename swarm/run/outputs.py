"""The files a run writes: summary.json and trajectories.npz (docs/outputs.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["write_outputs"]


def write_outputs(out: Path, result) -> tuple[Path, Path]:
    """summary.json and trajectories.npz (docs/outputs.md) of a one-shot plan (`OneShotResult`)
    or an in-process MPC run (`MPCResult`: also the goals of every step, as `swarm up` writes)."""
    out.mkdir(parents=True, exist_ok=True)
    sp = out / "summary.json"
    sp.write_text(json.dumps(result.summary, indent=2))
    tp = out / "trajectories.npz"
    world = getattr(result, "problem", None) or result.scenario
    m = world.model
    goals = {"goals": world.goals} if hasattr(result, "problem") else {"goals": result.goals[-1], "goals_per_step": result.goals}
    np.savez(tp, x=result.x, u=result.u, dt=m.dt, r_min=world.r_min, u_max=m.u_max, model=m.name, **goals)
    return sp, tp
