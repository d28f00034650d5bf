"""Fields of the result lines that `swarm up` and `swarm plan` share."""

from __future__ import annotations

__all__ = ["safety_field"]


def safety_field(s: dict) -> str:
    """The safety field of a result line: how often the filter changed a command (and braked)."""
    sf = s.get("safety") or {}
    if not sf.get("filtered"):
        return "safety=off  "
    brakes = f", {sf['brakes']} brakes" if sf.get("brakes") else ""
    dead = f", {sf['deadlocks']} deadlocked" if sf.get("deadlocks") else ""
    return f"safety={sf['interventions']} interventions{brakes}{dead}  "
