"""The files a run writes: summary.json and trajectories.npz (docs/outputs.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["save_trajectories", "task_outcome", "write_outputs"]


def task_outcome(s: dict) -> list[str]:
    """What an MPC run's task judges, as the `key=value` fields of its result lines (from its
    summary.json): robots home and the largest distance to a goal; in the warehouse, whose goals
    move on when reached (a goal error there means nothing), the deliveries, the robots that made
    the target each had to make, and the deadlocks."""
    if "deliveries" in s:
        per, target = s.get("deliveries_per_robot"), s.get("deliveries_target")
        made = f" ({sum(d >= target for d in per)}/{len(per)} robots made {target})" if per and target else ""
        return [f"deliveries={s['deliveries']}{made}", f"deadlocks={s['deadlocks']}"]
    err = max(s["goal_errors"]) if s.get("goal_errors") else None
    return [f"reached={s.get('reached', '-')}/{len(s.get('goal_errors') or [])}", f"max_goal_err={'-' if err is None else f'{err:.3f}'}"]


def save_trajectories(path: Path, x, u, world, goals, goals_per_step=None) -> None:
    """trajectories.npz (docs/outputs.md): states, inputs, the model's dt, r_min, u_max and name,
    the goals (an MPC run's last ones) and, for an MPC run, the goals of every step. `world`:
    anything with `.model` and `.r_min` (a one-shot problem, an MPC scenario)."""
    m = world.model
    extra = {} if goals_per_step is None else {"goals_per_step": goals_per_step}
    np.savez(path, x=x, u=u, dt=m.dt, r_min=world.r_min, u_max=m.u_max, model=m.name, goals=goals, **extra)


def write_outputs(out: Path, result) -> tuple[Path, Path]:
    """summary.json and trajectories.npz of a one-shot plan (`OneShotResult`) or an in-process
    MPC run (`MPCResult`: also the goals of every step, as `swarm up` writes)."""
    out.mkdir(parents=True, exist_ok=True)
    sp = out / "summary.json"
    sp.write_text(json.dumps(result.summary, indent=2))
    tp = out / "trajectories.npz"
    if hasattr(result, "problem"):
        save_trajectories(tp, result.x, result.u, result.problem, result.problem.goals)
    else:
        save_trajectories(tp, result.x, result.u, result.scenario, result.goals[-1], result.goals)
    return sp, tp
