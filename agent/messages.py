"""Messages the transport-free agents exchange; runtimes carry them (engine queues, Zenoh)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CopyMsg", "ConsensusMsg", "PlanMsg", "Message", "ROUND_LG", "ROUND_GL"]

ROUND_LG = "lg"  # local -> global: copies to their owner
ROUND_GL = "gl"  # global -> local: consensus values to every holder of a copy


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


Message = CopyMsg | ConsensusMsg | PlanMsg
