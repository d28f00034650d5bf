"""Receding-horizon (MPC) scenarios: Dubins circle, warehouse with continuous tasks, 3D drones.

A scenario is data (model, starts, goals, limits, scenery) plus task logic that the sim
runs every control step (`TaskLogic.update`): it may hand out new goals (warehouse) and
decides when the run is done. The same definition feeds the in-process runtime and the
multi-process sim. A scenario is a factory `factory(n, seed) -> MPCScenario` registered by
name (swarm/core/registry.py, kind "scenario"): the three below, and any an installed package
adds through the `swarm.scenarios` entry-point group (docs/extending.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agent.local_qp import StageCost
from agent.models import Drone3D, DubinsCar, DynamicsModel
from swarm.core import registry
from swarm.core.errors import ConfigError

__all__ = ["Box", "MPCScenario", "TaskLogic", "GoalReaching", "WarehouseTasks", "make_scenario", "default_agents", "scenarios"]
# collision margin over r_min planned by every method in every MPC scenario, chosen once by
# scripts/sweep_mpc_margin.py (docs/sweeps/mpc_margin.md: 0.1 -> 4/8, 0.2 -> 6/8, 0.3 -> 6/8
# successes at P_delay 0.6 over DA/FP/RB/FC; ties to the smaller margin)
MARGIN = 0.2
# the drones' speed limit per axis (m/s), chosen once for every method by
# scripts/sweep_drone_speed.py (docs/sweeps/drone_speed.md): the zero-delay swap then takes
# about the paper's synchronous-ADMM time (6.68 s). At 3 m/s a drone's crossing partner
# entered its 3 nearest only 2-3 control steps before contact: at zero delay DA collided on
# half the seeds and FC on all of them.
DRONE_V_MAX = 1.0


@dataclass(frozen=True)
class Box:
    """A static axis-aligned box of scenery: centre and half extents (m)."""

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    color: tuple[float, float, float, float] = (0.55, 0.55, 0.6, 1.0)


@dataclass
class MPCScenario:
    name: str
    model: DynamicsModel
    x0: np.ndarray  # (N, nx)
    goals: np.ndarray  # (N, nx) initial goals
    r_min: float
    margin: float
    time_limit: float
    goal_tol: float
    q: np.ndarray
    r: np.ndarray
    qf: np.ndarray
    K: int = 40
    k_neighbours: int = 3
    x_bounds: tuple[np.ndarray, np.ndarray] | None = None
    boxes: list[Box] = field(default_factory=list)
    geometry: dict = field(default_factory=dict)
    seed: int = 0
    task: Callable[[MPCScenario], TaskLogic] | None = None  # what the sim runs every step; None: everyone to its goal

    @property
    def n(self) -> int:
        return len(self.x0)

    @property
    def steps(self) -> int:
        """Control steps until the time limit: the most a run takes (it ends sooner when done)."""
        return int(np.ceil(self.time_limit / self.model.dt - 1e-9))

    def cost(self, goal: np.ndarray) -> StageCost:
        return StageCost(goal=np.array(goal, float), q=self.q, r=self.r, qf=self.qf)

    def task_logic(self) -> TaskLogic:
        return (self.task or GoalReaching)(self)


class TaskLogic:
    """What the sim asks of the scenario every control step. The sim's progress count (`Episode.reached`,
    on the live line) counts what `counts` names, of which the task needs `needed` at least."""

    goals: np.ndarray
    done: bool
    makespan: float | None
    counts: str
    needed: int
    # the columns of its metrics() that an experiment's report tabulates: (column, label, unit)
    report: tuple[tuple[str, str, str], ...] = ()

    def update(self, states: np.ndarray, t: float) -> None: ...

    def metrics(self) -> dict: ...


class GoalReaching(TaskLogic):
    """Everyone to a fixed goal; done when all are within tolerance."""

    def __init__(self, sc: MPCScenario) -> None:
        self.sc = sc
        self.goals = sc.goals.copy()
        self.done = False
        self.makespan: float | None = None
        self.reached = np.zeros(sc.n, dtype=bool)
        self.counts, self.needed = "reached", sc.n

    def errors(self, states: np.ndarray) -> np.ndarray:
        pos = np.array(self.sc.model.pos_idx)
        return np.linalg.norm(states[:, pos] - self.goals[:, pos], axis=1)

    def update(self, states: np.ndarray, t: float) -> None:
        self.reached = self.errors(states) <= self.sc.goal_tol
        if self.reached.all() and not self.done:
            self.done = True
            self.makespan = t

    def metrics(self) -> dict:
        return {"reached": int(self.reached.sum())}


class WarehouseTasks(TaskLogic):
    """Continuous, asynchronous assignment between two facing conveyor belts.

    Each robot carries a box to a slot on the opposite belt; on arrival it is at once given
    a new slot on the other belt (seeded, avoiding slots others are heading to). Done when
    every robot has made `deliveries_target` deliveries; a robot that gets no closer to its
    goal for `deadlock_s` is deadlocked.
    """

    report = (("deliveries", "deliveries (all robots, until done or the time limit)", ""), ("deadlocks", "robots deadlocked (no progress for 10 s)", ""))

    def __init__(self, sc: MPCScenario, deliveries_target: int = 2, deadlock_s: float = 10.0) -> None:
        self.sc = sc
        self.rng = np.random.default_rng([sc.seed, 11])
        self.goals = sc.goals.copy()
        self.side = np.array(sc.geometry["goal_side"], dtype=int)  # belt index (0 left, 1 right) of each goal
        self.slots = np.array(sc.geometry["slots_y"])
        self.belt_x = np.array(sc.geometry["belt_x"])
        self.deliveries = np.zeros(sc.n, dtype=int)
        self.target = deliveries_target
        self.counts, self.needed = "delivered", deliveries_target * sc.n  # done takes `target` from each robot
        self.deadlock_s = deadlock_s
        self.best = np.full(sc.n, np.inf)
        self.best_t = np.zeros(sc.n)
        self.deadlocks = 0
        self.deadlocked = np.zeros(sc.n, dtype=bool)
        self.done = False
        self.makespan: float | None = None
        self.events: list[dict] = []

    def _new_goal(self, i: int) -> None:
        side = 1 - self.side[i]
        taken = {round(float(g[1]), 3) for j, g in enumerate(self.goals) if j != i and self.side[j] == side}
        free = [y for y in self.slots if round(float(y), 3) not in taken] or list(self.slots)
        y = float(self.rng.choice(free))
        g = self.goals[i].copy()
        g[0], g[1] = self.belt_x[side], y
        self.goals[i] = g
        self.side[i] = side

    def update(self, states: np.ndarray, t: float) -> None:
        err = np.linalg.norm(states[:, :2] - self.goals[:, :2], axis=1)
        for i in np.nonzero(err <= self.sc.goal_tol)[0]:
            self.deliveries[i] += 1
            self.events.append({"t": t, "robot": int(i), "delivery": int(self.deliveries[i])})
            self._new_goal(i)
            self.best[i], self.best_t[i] = np.inf, t
        err = np.linalg.norm(states[:, :2] - self.goals[:, :2], axis=1)
        better = err < self.best - 0.1
        self.best[better], self.best_t[better] = err[better], t
        stuck = (t - self.best_t > self.deadlock_s) & ~self.deadlocked
        self.deadlocks += int(stuck.sum())
        self.deadlocked |= stuck
        if not self.done and np.all(self.deliveries >= self.target):
            self.done = True
            self.makespan = t

    def metrics(self) -> dict:
        return {"deliveries": int(self.deliveries.sum()), "deliveries_per_robot": self.deliveries.tolist(), "deliveries_target": self.target, "deadlocks": self.deadlocks}


def _dubins_costs():
    return (np.array([1.0, 1.0, 0.0, 0.05]), np.array([0.1, 0.1]), np.array([10.0, 10.0, 0.0, 1.0]))


def circle(n: int = 8, seed: int = 0, radius: float | None = None) -> MPCScenario:
    """N Dubins cars on a circle swap to the antipodal points."""
    model = DubinsCar(0.075, a_max=2.0, omega_max=2.0, v_min=0.0, v_max=1.5)
    r_min = 0.5
    R = radius if radius is not None else max(3.5, 3.0 * n * r_min / (2 * np.pi))
    rng = np.random.default_rng([seed, 5])
    ang = 2 * np.pi * np.arange(n) / n + rng.uniform(-1, 1, n) * 0.05 / R
    p = R * np.stack([np.cos(ang), np.sin(ang)], 1)
    heading = np.arctan2(-p[:, 1], -p[:, 0])
    x0 = np.column_stack([p, heading, np.zeros(n)])
    goals = np.column_stack([-p, heading, np.zeros(n)])
    q, r, qf = _dubins_costs()
    return MPCScenario(
        "circle", model, x0, goals, r_min, MARGIN, 20.0, 0.2, q, r, qf, seed=seed,
        geometry={"radius": R, "starts": p.tolist(), "goals": (-p).tolist()},
    )


def warehouse(n: int = 8, seed: int = 0) -> MPCScenario:
    """Two conveyor belts along y at x = +-W; robots shuttle boxes between them."""
    model = DubinsCar(0.075, a_max=2.0, omega_max=2.0, v_min=0.0, v_max=1.5)
    r_min = 0.5
    W = 4.0  # belt face x
    belt_x = [-W + 0.5, W - 0.5]  # where a robot docks
    half_len = max(3.0, 0.5 * n * 0.9)
    slots = np.linspace(-half_len + 0.5, half_len - 0.5, max(n, 4))
    rng = np.random.default_rng([seed, 3])
    side0 = np.arange(n) % 2  # robots start at alternating belts
    ys = rng.permutation(slots)[:n] if len(slots) >= n else slots[:n]
    x0 = np.column_stack([np.where(side0 == 0, belt_x[0], belt_x[1]), ys, np.where(side0 == 0, 0.0, np.pi), np.zeros(n)])
    gy = rng.permutation(slots)[:n]
    goal_side = 1 - side0
    goals = np.column_stack([np.where(goal_side == 0, belt_x[0], belt_x[1]), gy, np.zeros(n), np.zeros(n)])
    lo = np.array([belt_x[0] - 0.05, -half_len - 1.0, -np.inf, model.v_min])
    hi = np.array([belt_x[1] + 0.05, half_len + 1.0, np.inf, model.v_max])
    boxes = [
        Box((-W - 0.4, 0.0, 0.25), (0.4, half_len + 0.5, 0.25), (0.2, 0.2, 0.25, 1.0)),
        Box((W + 0.4, 0.0, 0.25), (0.4, half_len + 0.5, 0.25), (0.2, 0.2, 0.25, 1.0)),
    ]
    q, r, qf = _dubins_costs()
    return MPCScenario(
        "warehouse", model, x0, goals, r_min, MARGIN, 60.0, 0.25, q, r, qf, x_bounds=(lo, hi), boxes=boxes, seed=seed, task=WarehouseTasks,
        geometry={"belt_x": belt_x, "slots_y": slots.tolist(), "goal_side": goal_side.tolist(), "belt_half_length": half_len},
    )


def drones(n: int = 10, seed: int = 0) -> MPCScenario:
    """N linear drones on a tilted ring swap through the shared volume at its centre."""
    model = Drone3D(0.075, v_max=DRONE_V_MAX)
    r_min = 0.5
    R = max(3.0, 3.0 * n * r_min / (2 * np.pi))
    rng = np.random.default_rng([seed, 9])
    ang = 2 * np.pi * np.arange(n) / n + rng.uniform(-1, 1, n) * 0.05 / R
    z = 1.5 + 0.5 * np.sin(2 * ang)
    p = np.column_stack([R * np.cos(ang), R * np.sin(ang), z])
    g = np.column_stack([-p[:, 0], -p[:, 1], 3.0 - z])
    x0 = np.hstack([p, np.zeros((n, 6))])
    goals = np.hstack([g, np.zeros((n, 6))])
    q = np.array([1.0] * 3 + [0.05] * 3 + [0.0] * 3)
    r = np.array([0.001] * 3 + [0.1] * 3)
    qf = np.array([10.0] * 3 + [1.0] * 3 + [0.1] * 3)
    lo = np.array([-np.inf, -np.inf, 0.3] + [-model.v_max] * 3 + [-model.a_max] * 3)
    hi = np.array([np.inf, np.inf, 4.0] + [model.v_max] * 3 + [model.a_max] * 3)
    return MPCScenario(
        "drones", model, x0, goals, r_min, MARGIN, 19.9, 0.2, q, r, qf, x_bounds=(lo, hi), seed=seed,
        geometry={"radius": R, "v_max": model.v_max, "starts": p.tolist(), "goals": g.tolist()},
    )


DEFAULT_N = 8  # a plug-in scenario's team when neither its registration nor its factory says (`agents`)


def scenarios() -> tuple[str, ...]:
    """Every registered MPC scenario: the three above, then installed plug-ins."""
    return registry.names("scenario")


def default_agents(name: str) -> int:
    """The scenario's robot count when none is given: its registered `agents` (the paper's team
    sizes for the built-ins), else the factory's own `agents` attribute, else DEFAULT_N."""
    e = registry.entry("scenario", name, "scenario")
    n = e.meta.get("agents")
    return int(n) if n is not None else int(getattr(e.load(), "agents", DEFAULT_N))


def make_scenario(name: str, n: int | None = None, seed: int = 0) -> MPCScenario:
    if name == "double_integrator":
        raise ConfigError("scenario", name, "trajectory optimisation: use `swarm plan`")
    if name not in scenarios():
        registry.raise_problem("scenario", name)
        raise ConfigError("scenario", name, f"one of {', '.join(scenarios())} (the swarm.scenarios plug-ins installed here included: a run's plug-in must be installed on every machine of the run)")
    return registry.make("scenario", name, n or default_agents(name), seed, what="scenario")

