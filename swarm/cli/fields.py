"""Fields of the result lines that `swarm up` and `swarm plan` share."""

from __future__ import annotations
from swarm.run.outputs import task_outcome

__all__ = ["mpc_outcome", "safety_field", "status"]


def status(s: dict) -> str:
    """The result line's first word."""
    return "SUCCESS" if s["success"] else "FAILURE"


def mpc_outcome(s: dict) -> str:
    """What an MPC run's world ended as: makespan, steps and ending, what its task judges (robots
    home and the largest goal error; deliveries and deadlocks in the warehouse: swarm.run.outputs.
    task_outcome), collisions, separation, fallbacks."""

    mk = s["makespan_s"]
    return (
        f"makespan={'-' if mk is None else f'{mk:.2f}s'} (sim time, {s['steps']} steps, end: {s['end']})  {'  '.join(task_outcome(s))}  "
        f"collisions={s['collisions']}  min_sep={s['min_separation']:.3f}  fallbacks={s['fallbacks']}  "
    )


def safety_field(s: dict) -> str:
    """The safety field of a result line: how often the filter changed a command (and braked)."""
    sf = s.get("safety") or {}
    if not sf.get("filtered"):
        return "safety=off  "
    brakes = f", {sf['brakes']} brakes" if sf.get("brakes") else ""
    dead = f", {sf['deadlocks']} deadlocked" if sf.get("deadlocks") else ""
    return f"safety={sf['interventions']} interventions{brakes}{dead}  "
