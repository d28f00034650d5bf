"""Messages the transport-free agents exchange; runtimes carry them (engine queues, Zenoh)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm.core.errors import MessageError
from swarm.core.keys import ROUND_GL, ROUND_LG

__all__ = ["CopyMsg", "ConsensusMsg", "PlanMsg", "Message", "ROUND_LG", "ROUND_GL", "from_envelope"]


@dataclass(frozen=True, slots=True)
class CopyMsg:
    """Agent src's copy of dst's trajectory, with the duals and penalties it was computed with."""

    src: int
    dst: int
    it: int
    x: np.ndarray = field(repr=False)
    u: np.ndarray = field(repr=False)
    y: np.ndarray = field(repr=False)
    lam: np.ndarray = field(repr=False)
    rho: float
    mu: float
    round = ROUND_LG
    kind = "copy"

    def payload(self) -> dict:
        return {"x": self.x, "u": self.u, "y": self.y, "lam": self.lam, "rho": float(self.rho), "mu": float(self.mu)}


@dataclass(frozen=True, slots=True)
class ConsensusMsg:
    """Owner src's consensus trajectory (z, w) for holder dst."""

    src: int
    dst: int
    it: int
    z: np.ndarray = field(repr=False)
    w: np.ndarray = field(repr=False)
    round = ROUND_GL
    kind = "consensus"

    def payload(self) -> dict:
        return {"z": self.z, "w": self.w}


@dataclass(frozen=True, slots=True)
class PlanMsg:
    """FC-Opt: src's own planned trajectory, a fixed prediction for dst."""

    src: int
    dst: int
    it: int
    x: np.ndarray = field(repr=False)
    u: np.ndarray = field(repr=False)
    round = ROUND_LG
    kind = "plan"

    def payload(self) -> dict:
        return {"x": self.x, "u": self.u}


Message = CopyMsg | ConsensusMsg | PlanMsg


def from_envelope(env) -> Message:
    """The agent message carried by a decoded envelope (swarm.core.wire) of kind copy / consensus / plan."""
    p = env.payload
    if env.kind == "copy":
        return CopyMsg(env.src, env.dst, env.it, p["x"], p["u"], p["y"], p["lam"], p["rho"], p["mu"])
    if env.kind == "consensus":
        return ConsensusMsg(env.src, env.dst, env.it, p["z"], p["w"])
    if env.kind == "plan":
        return PlanMsg(env.src, env.dst, env.it, p["x"], p["u"])
    raise MessageError("kind", f"{env.kind!r} is not an agent message")
