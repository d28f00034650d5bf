"""Trajectory-optimisation problems: the data every runtime needs to plan one shot.

`circle_swap` is the paper's first experiment: N double integrators evenly spaced on a
circle, each going to the antipodal point, all paths crossing the centre.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agent.horizon import nearest_neighbourhoods
from agent.local_qp import StageCost
from agent.models import DoubleIntegrator2D, DynamicsModel
from swarm.core.errors import ConfigError

__all__ = ["CostWeights", "CircleSwapConfig", "TrajoptProblem", "circle_swap"]


@dataclass(frozen=True)
class CostWeights:
    """Diagonal weights of J_i; one choice for every method (see docs/sweeps)."""

    q_pos: float = 1.0
    q_vel: float = 0.0
    r: float = 0.1
    qf_pos: float = 100.0
    qf_vel: float = 100.0


@dataclass(frozen=True)
class CircleSwapConfig:
    n_agents: int = 8
    K: int = 40
    dt: float = 0.075
    r_min: float = 0.5
    a_max: float = 4.0
    radius: float | None = None  # None: max(2, 3 N r_min / (2 pi)) so neighbours on the circle stay 3 r_min apart
    jitter: float = 0.05  # seeded tangential perturbation of the starts (m), so trials differ at zero delay
    bulge: float = 0.1  # lateral offset of the initial guess (m): breaks the exact symmetry at the centre
    neighbourhood: int | None = None  # None: every agent (trajectory optimisation); else k nearest incl. self
    cost: CostWeights = field(default_factory=CostWeights)

    def __post_init__(self) -> None:
        if int(self.n_agents) != self.n_agents or self.n_agents < 2:
            raise ConfigError("agents", self.n_agents, "an integer >= 2")
        if self.K < 2:
            raise ConfigError("K", self.K, ">= 2")
        if self.neighbourhood is not None and not (1 <= self.neighbourhood <= self.n_agents):
            raise ConfigError("neighbourhood", self.neighbourhood, f"1..{self.n_agents} (self included)")

    @property
    def circle_radius(self) -> float:
        if self.radius is not None:
            return self.radius
        return max(2.0, 3.0 * self.n_agents * self.r_min / (2 * np.pi))


@dataclass
class TrajoptProblem:
    name: str
    model: DynamicsModel
    K: int
    r_min: float
    x0: np.ndarray  # (N, nx)
    goals: np.ndarray  # (N, nx)
    costs: list[StageCost]
    x_init: np.ndarray  # (N, K+1, nx)
    u_init: np.ndarray  # (N, K, nu)
    neighbours: list[list[int]]  # N_i, self first
    geometry: dict

    @property
    def n(self) -> int:
        return len(self.x0)

    def holders(self) -> list[list[int]]:
        """P_l = {i : l in N_i}, self first."""
        P: list[list[int]] = [[l] for l in range(self.n)]
        for i, nb in enumerate(self.neighbours):
            for j in nb:
                if j != i:
                    P[j].append(i)
        return P


def circle_swap(cfg: CircleSwapConfig, seed: int = 0) -> TrajoptProblem:
    N, K = cfg.n_agents, cfg.K
    model = DoubleIntegrator2D(cfg.dt, a_max=cfg.a_max)
    R = cfg.circle_radius
    rng = np.random.default_rng([seed, 7])
    ang = 2 * np.pi * np.arange(N) / N + rng.uniform(-1, 1, N) * cfg.jitter / R
    start = R * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    goal = -start
    x0 = np.hstack([start, np.zeros((N, 2))])
    goals = np.hstack([goal, np.zeros((N, 2))])
    w = cfg.cost
    cost = lambda g: StageCost(  # noqa: E731
        goal=g,
        q=np.array([w.q_pos, w.q_pos, w.q_vel, w.q_vel]),
        r=np.array([w.r, w.r]),
        qf=np.array([w.qf_pos, w.qf_pos, w.qf_vel, w.qf_vel]),
    )
    s = np.linspace(0.0, 1.0, K + 1)
    direction = goal - start
    perp = np.stack([-direction[:, 1], direction[:, 0]], axis=1) / np.linalg.norm(direction, axis=1, keepdims=True)
    p = start[:, None, :] + s[None, :, None] * direction[:, None, :] + cfg.bulge * np.sin(np.pi * s)[None, :, None] * perp[:, None, :]
    v = np.gradient(p, cfg.dt, axis=1)
    x_init = np.concatenate([p, v], axis=2)
    x_init[:, 0] = x0
    u_init = np.zeros((N, K, 2))
    if cfg.neighbourhood is None or cfg.neighbourhood >= N:
        nbrs = [[i] + [j for j in range(N) if j != i] for i in range(N)]
    else:
        nbrs = nearest_neighbourhoods(start, cfg.neighbourhood)
    return TrajoptProblem(
        name="circle_swap",
        model=model,
        K=K,
        r_min=cfg.r_min,
        x0=x0,
        goals=goals,
        costs=[cost(g) for g in goals],
        x_init=x_init,
        u_init=u_init,
        neighbours=nbrs,
        geometry={
            "radius": R,
            "n_agents": N,
            "r_min": cfg.r_min,
            "a_max": cfg.a_max,
            "jitter": cfg.jitter,
            "bulge": cfg.bulge,
            "starts": start.tolist(),
            "goals": goal.tolist(),
        },
    )
