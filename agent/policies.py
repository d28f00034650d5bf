"""Penalty policies: the one seam where the ADMM methods differ (docs/architecture.md §2 table).

Every method answers two questions: which (rho, mu) agent i uses for its copy of j in
the local and dual updates, given the staleness d of z_j at i; and which weight owner l
gives a copy from i in the global update, given that copy's staleness. RB-ADMM also
adapts its own penalty from residuals.

A method is a factory `factory(rho_base, mu_base, d_max) -> PenaltyPolicy` registered by name
(swarm/core/registry.py, kind "policy"): the four of the paper below, and any an installed
package adds through the `swarm.policies` entry-point group (docs/extending.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from swarm.core import registry
from swarm.core.errors import ConfigError

__all__ = [
    "PenaltyPolicy",
    "DelayAware",
    "FixedPolicy",
    "ResidualBalancing",
    "NOT_POLICIES",
    "admm_methods",
    "delay_aware",
    "fixed_penalty",
    "lower_bound",
    "make_policy",
    "methods",
    "residual_balancing",
]

NOT_POLICIES = ("fc", "central")  # methods without consensus: FC-Opt (agent/fc.py) and the joint QP (agent/central.py)


def admm_methods() -> tuple[str, ...]:
    """Every registered penalty policy: the paper's four, then installed plug-ins."""
    return registry.names("policy")


def methods() -> tuple[str, ...]:
    """Every method a run may name: the ADMM ones, FC-Opt and the centralised reference."""
    return admm_methods() + NOT_POLICIES


class PenaltyPolicy(Protocol):
    name: str
    rho_base: float
    mu_base: float

    def local(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rho, mu) per link for staleness d (int array) of the z the agent consumes."""
        ...

    def global_weights(self, d: np.ndarray, sent_rho: np.ndarray, sent_mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rho_hat, mu_hat) per received copy, from its staleness and the penalty it carried."""
        ...

    def equal_weights_in_avg(self) -> bool:
        """True where the paper's `avg` update is a plain average (LB, FP)."""
        ...

    def observe(self, primal: float, dual: float) -> None:
        """Residuals of the iteration just finished (RB adapts here; others ignore)."""
        ...


@dataclass
class DelayAware:
    """DA-ADMM: rho_base / (1 + d) in the local, dual and global updates."""

    rho_base: float
    mu_base: float
    name: str = "da"

    def local(self, d):
        s = 1.0 / (1.0 + np.asarray(d, dtype=float))
        return self.rho_base * s, self.mu_base * s

    def global_weights(self, d, sent_rho, sent_mu):
        return self.local(d)

    def equal_weights_in_avg(self) -> bool:
        return False

    def observe(self, primal: float, dual: float) -> None:
        pass


@dataclass
class FixedPolicy:
    """A penalty fixed for the whole run; the paper's `avg` update weights copies equally."""

    rho: float
    mu: float
    rho_base: float
    mu_base: float
    name: str

    def local(self, d):
        n = np.shape(d)
        return np.full(n, self.rho), np.full(n, self.mu)

    def global_weights(self, d, sent_rho, sent_mu):
        return self.local(d)

    def equal_weights_in_avg(self) -> bool:
        return True

    def observe(self, primal: float, dual: float) -> None:
        pass


def delay_aware(rho_base: float, mu_base: float, d_max: int) -> DelayAware:
    """DA-ADMM (d_max unused: the penalty follows each message's own staleness)."""
    return DelayAware(rho_base, mu_base)


def lower_bound(rho_base: float, mu_base: float, d_max: int) -> FixedPolicy:
    """LB-ADMM: rho_base / (1 + d_max), fixed for the whole run."""
    s = 1.0 / (1.0 + d_max)
    return FixedPolicy(rho_base * s, mu_base * s, rho_base, mu_base, "lb")


def fixed_penalty(rho_base: float, mu_base: float, d_max: int) -> FixedPolicy:
    """FP-ADMM: rho_base, fixed."""
    return FixedPolicy(rho_base, mu_base, rho_base, mu_base, "fp")


@dataclass
class ResidualBalancing:
    """RB-ADMM (Boyd et al. 3.4.1 / Wohlberg): x tau if |r| > m|s|, / tau if |s| > m|r|.

    The agent's own rho_i is used for all its links and is carried in its messages; the
    owner weights each copy with the sender's rho. Duals are unscaled, so no rescaling is
    needed when rho changes. rho_i stays within [rho_base/100, 100 rho_base].
    """

    rho_base: float
    mu_base: float
    m: float = 10.0
    tau: float = 2.0
    name: str = "rb"

    def __post_init__(self) -> None:
        self.scale = 1.0

    def local(self, d):
        n = np.shape(d)
        return np.full(n, self.rho_base * self.scale), np.full(n, self.mu_base * self.scale)

    def global_weights(self, d, sent_rho, sent_mu):
        return np.asarray(sent_rho, dtype=float), np.asarray(sent_mu, dtype=float)

    def equal_weights_in_avg(self) -> bool:
        return False

    def observe(self, primal: float, dual: float) -> None:
        if primal > self.m * dual:
            self.scale *= self.tau
        elif dual > self.m * primal:
            self.scale /= self.tau
        self.scale = float(np.clip(self.scale, 0.01, 100.0))


def residual_balancing(rho_base: float, mu_base: float, d_max: int) -> ResidualBalancing:
    """RB-ADMM (d_max unused: the penalty follows the residuals)."""
    return ResidualBalancing(rho_base, mu_base)


def make_policy(method: str, rho_base: float, mu_base: float, d_max: int) -> PenaltyPolicy:
    """The registered policy `method` (built-in or plug-in) for these bases."""
    if not (rho_base > 0 and mu_base > 0):
        raise ConfigError("rho_base/mu_base", (rho_base, mu_base), "both > 0")
    return registry.make("policy", method, rho_base, mu_base, d_max, what="method")
