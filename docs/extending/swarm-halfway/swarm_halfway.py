"""An example swarm plug-in: a penalty policy, a robot model, a scenario and a QP backend.

`halfway`: DA-ADMM's penalty halved in the staleness, rho_base / (1 + d / 2), in the local,
dual and global updates (an ADMM variant is one PenaltyPolicy). `damped`: a planar double
integrator with linear drag. `corridor`: robots of that model swap ends of a corridor.
`osqp-tight`: OSQP at tolerances 100 times tighter than the run's.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from agent.models import DoubleIntegrator2D
from agent.policies import DelayAware
from agent.qp_solvers import OsqpBackend
from sim.scenarios.mpc import MPCScenario


class Halfway(DelayAware):
    """rho_base / (1 + d / 2): a stale message keeps more of its weight than under DA."""

    def local(self, d):
        s = 1.0 / (1.0 + 0.5 * np.asarray(d, dtype=float))
        return self.rho_base * s, self.mu_base * s


def halfway(rho_base: float, mu_base: float, d_max: int) -> Halfway:
    return Halfway(rho_base, mu_base, name="halfway")


class Damped(DoubleIntegrator2D):
    """x = (px, py, vx, vy), u = (ax, ay), with drag c: v' = u - c v (exact discretisation)."""

    name = "damped"

    def __init__(self, dt: float = 0.075, c: float = 0.5, a_max: float = 2.0, v_max: float = 1.5) -> None:
        super().__init__(dt, a_max=a_max, v_max=v_max)
        e = np.exp(-c * dt)
        g, h = (1 - e) / c, (dt - (1 - e) / c) / c  # velocity and position gains of a held input
        self.A = np.block([[np.eye(2), g * np.eye(2)], [np.zeros((2, 2)), e * np.eye(2)]])
        self.B = np.vstack([h * np.eye(2), g * np.eye(2)])


def corridor(n: int, seed: int) -> MPCScenario:
    """n robots in two rows 6 m apart swap rows through a corridor of width 2 n r_min."""
    model = Damped(0.075)
    rng = np.random.default_rng([seed, 1])
    y = (np.arange(n) - (n - 1) / 2) * 1.0 + rng.uniform(-0.05, 0.05, n)
    side = np.where(np.arange(n) % 2 == 0, -3.0, 3.0)
    x0 = np.column_stack([side, y, np.zeros(n), np.zeros(n)])
    goals = np.column_stack([-side, y[::-1], np.zeros(n), np.zeros(n)])
    q, r, qf = np.array([1.0, 1.0, 0.05, 0.05]), np.array([0.1, 0.1]), np.array([10.0, 10.0, 1.0, 1.0])
    return MPCScenario("corridor", model, x0, goals, 0.5, 0.2, 15.0, 0.2, q, r, qf, seed=seed,
                       geometry={"starts": x0[:, :2].tolist(), "goals": goals[:, :2].tolist()})


corridor.agents = 6  # the team when none is given


def osqp_tight(structure, config) -> OsqpBackend:
    """A QP backend: OsqpBackend with the run's OSQP settings, tolerances / 100."""
    o = config.osqp
    backend = OsqpBackend(structure, replace(o, eps_abs=o.eps_abs / 100, eps_rel=o.eps_rel / 100))
    backend.name = "osqp-tight"
    return backend
