"""The paper's communication delay model, shared by the in-process engine and the proxy.

For every directed link (src -> dst), each round (lg, gl) and each iteration t, with
probability `delay_prob` the message is held d ~ U{1..max_delay} iterations, else it is
delivered at once; with `drop_prob` (beyond the paper) it never arrives. Each decision
comes from a generator keyed by (seed, round, src, dst, t), so a seed's realisation does
not depend on the iteration budget, the method or the order in which links are asked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.core.errors import ConfigError
from swarm.core.limits import SEED_MAX, SEED_WHY, check_int, check_number

__all__ = ["DelayConfig", "Decision", "DelayModel", "ROUND_IDS"]

ROUND_IDS = {"lg": 0, "gl": 1}


@dataclass(frozen=True)
class DelayConfig:
    delay_prob: float = 0.0
    max_delay: int = 0
    drop_prob: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        check_number("delay_prob", self.delay_prob, 0.0, 1.0)
        check_number("drop_prob", self.drop_prob, 0.0, 1.0)
        check_int("max_delay", self.max_delay, 0)
        if self.delay_prob > 0 and self.max_delay < 1:
            raise ConfigError("max_delay", self.max_delay, ">= 1 when delay_prob > 0")
        check_int("seed", self.seed, 0, SEED_MAX, SEED_WHY)

    @property
    def d_max(self) -> int:
        """The bound LB-ADMM uses: 0 when nothing is ever delayed (the paper's Table II note)."""
        return self.max_delay if self.delay_prob > 0 else 0


@dataclass(frozen=True, slots=True)
class Decision:
    round: str
    src: int
    dst: int
    it: int
    delay: int
    dropped: bool

    def as_dict(self) -> dict:
        return {"round": self.round, "src": self.src, "dst": self.dst, "it": self.it, "delay": self.delay, "dropped": self.dropped}


class DelayModel:
    """Decides, per message, how many iterations it is held or whether it is dropped."""

    def __init__(self, cfg: DelayConfig, record: bool = True) -> None:
        self.cfg = cfg
        self.record = record
        self.log: list[Decision] = []

    def decide(self, round: str, src: int, dst: int, it: int) -> Decision:
        cfg = self.cfg
        if round not in ROUND_IDS:
            raise ConfigError("round", round, f"one of {', '.join(ROUND_IDS)}")
        if src == dst or (cfg.delay_prob == 0 and cfg.drop_prob == 0):
            dec = Decision(round, src, dst, it, 0, False)
        else:
            if it < 0 or src < 0 or dst < 0:
                raise ConfigError("link/iteration", (src, dst, it), "non-negative integers")
            r = np.random.default_rng([cfg.seed, ROUND_IDS[round], src, dst, it]).random(3)
            dropped = bool(r[0] < cfg.drop_prob)
            delay = 1 + min(int(r[2] * cfg.max_delay), cfg.max_delay - 1) if r[1] < cfg.delay_prob else 0
            dec = Decision(round, src, dst, it, delay, dropped)
        if self.record:
            self.log.append(dec)
        return dec
