"""Fields of the result lines that `swarm up` and `swarm plan` share."""

from __future__ import annotations

__all__ = ["mpc_outcome", "safety_field", "status"]


def status(s: dict) -> str:
    """The result line's first word."""
    return "SUCCESS" if s["success"] else "FAILURE"


def mpc_outcome(s: dict) -> str:
    """What an MPC run's world ended as: makespan, steps and ending, robots home (or deliveries and
    deadlocks in the warehouse), collisions, separation, goal error, fallbacks."""
    mk = s["makespan_s"]
    extra = f"deliveries={s['deliveries']} deadlocks={s['deadlocks']}  " if "deliveries" in s else f"reached={s.get('reached')}/{len(s['goal_errors'])}  "
    return (
        f"makespan={'-' if mk is None else f'{mk:.2f}s'} (sim time, {s['steps']} steps, end: {s['end']})  {extra}"
        f"collisions={s['collisions']}  min_sep={s['min_separation']:.3f}  max_goal_err={max(s['goal_errors']):.3f}  fallbacks={s['fallbacks']}  "
    )


def safety_field(s: dict) -> str:
    """The safety field of a result line: how often the filter changed a command (and braked)."""
    sf = s.get("safety") or {}
    if not sf.get("filtered"):
        return "safety=off  "
    brakes = f", {sf['brakes']} brakes" if sf.get("brakes") else ""
    dead = f", {sf['deadlocks']} deadlocked" if sf.get("deadlocks") else ""
    return f"safety={sf['interventions']} interventions{brakes}{dead}  "
