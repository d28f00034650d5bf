"""Simulation backends: `reset / step / states / time / contacts / shutdown`.

`KinematicBackend` integrates each robot's true model (RK4 sub-steps for the Dubins car,
the exact discretisation for linear models): no scenery, no physics, for fast sweeps and
tests. `sim/world.py` has the PyBullet world with the same interface.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from agent.models import DynamicsModel

__all__ = ["SimBackend", "KinematicBackend", "BACKENDS"]

BACKENDS = ("pybullet", "kinematic")


class SimBackend(Protocol):
    time: float

    def reset(self, x0: np.ndarray) -> None: ...
    def step(self, u: np.ndarray) -> None: ...
    def states(self) -> np.ndarray: ...
    def contacts(self) -> set[tuple[int, int]]: ...
    def show_goals(self, goals: np.ndarray) -> None: ...
    def shutdown(self) -> None: ...


class KinematicBackend:
    def __init__(self, model: DynamicsModel, dt: float) -> None:
        self.model, self.dt = model, dt
        self.time = 0.0
        self._x: np.ndarray | None = None

    def reset(self, x0: np.ndarray) -> None:
        self._x = np.array(x0, float)
        self.time = 0.0

    def step(self, u: np.ndarray) -> None:
        lo, hi = self.model.u_min, self.model.u_max
        self._x = self.model.motion(self._x, np.clip(u, lo, hi), self.dt)
        self.time += self.dt

    def states(self) -> np.ndarray:
        return self._x.copy()

    def contacts(self) -> set[tuple[int, int]]:
        return set()

    def show_goals(self, goals: np.ndarray) -> None:
        pass  # no scenery to draw them in

    def shutdown(self) -> None:
        self._x = None
