"""One MPC episode of the world, transport-free: apply each robot's input, step, judge, run the task.

The in-process runner and the sim process both step the world through an `Episode`, so a
lock-step deployed run with every command on time executes what the in-process run does.
"""

from __future__ import annotations

import math

import numpy as np

from sim.backend import SimBackend
from sim.safety import SafetyLog, separation

__all__ = ["Episode"]


class Episode:
    """The world of one scenario over a run: `apply(cmds)` is one control step.

    A collision is bodies touching or centres closer than r_min; the episode is over at a
    collision, when the task is done, or at the time limit."""

    def __init__(self, sc, backend: SimBackend) -> None:
        self.sc, self.model, self.sim = sc, sc.model, backend
        self.pos = list(sc.model.pos_idx)
        self.task = sc.task_logic()
        self.states = backend.states()
        self.xs, self.us, self.goals = [self.states.copy()], [], []
        self.fallbacks = 0
        self.fallbacks_by_robot = np.zeros(sc.n, dtype=int)
        self.safety = SafetyLog(sc.n)
        self.missing = 0
        self.collisions: set[tuple[int, int]] = set()
        self.contacts = 0
        self.min_sep = math.inf
        self.steps = sc.steps
        self.step = 0
        self.stopped = False  # the run was stopped from outside before its end (the sim process's)

    @property
    def n(self) -> int:
        return self.sc.n

    @property
    def over(self) -> bool:
        return bool(self.task.done or self.collisions or self.step >= self.steps)

    @property
    def reason(self) -> str:
        if self.collisions:
            return "collision"
        if self.task.done:
            return "done"
        if self.step >= self.steps:
            return "time limit"
        return "stopped" if self.stopped else ""

    def reached(self) -> int:
        r = getattr(self.task, "reached", None)
        if r is not None:
            return int(np.sum(r))
        return int(self.task.metrics().get("deliveries", 0))

    def apply(self, cmds: list) -> np.ndarray:
        """One step. cmds[i]: (u, ok) or (u, ok, safety) or None (no command in time); a robot
        whose command is missing or whose local solve failed gets its fallback (counted);
        `safety` (agent/safety.SafetyOutcome) is what the robot's safety filter did to u, logged.
        Returns the inputs."""
        u = np.empty((self.n, self.model.nu))
        for i, c in enumerate(cmds):
            if c is not None and c[1]:  # the QP meets the input box to solver tolerance: clip what is sent
                u[i] = np.clip(c[0], self.model.u_min, self.model.u_max)
                if len(c) > 2 and c[2] is not None:
                    self.safety.add(self.step, i, c[2])
            else:
                u[i] = self.model.fallback(self.states[i])
                self.fallbacks += 1
                self.fallbacks_by_robot[i] += 1
                self.missing += int(c is None)
        self.goals.append(self.task.goals.copy())
        self.sim.step(u)
        self.states = self.sim.states()
        self.us.append(u)
        self.xs.append(self.states.copy())
        d_min, close = separation(self.states, self.pos, self.sc.r_min)
        self.min_sep = min(self.min_sep, d_min)
        touch = self.sim.contacts()
        self.contacts += len(touch)
        self.collisions |= close | touch
        self.task.update(self.states, self.sim.time)
        self.sim.show_goals(self.task.goals)
        self.step += 1
        return u

    def trajectories(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Executed states (N, T+1, nx), applied inputs (N, T, nu), goals per step (T, N, nx)."""
        x = np.stack(self.xs, axis=1)
        u = np.stack(self.us, 1) if self.us else np.zeros((self.n, 0, self.model.nu))
        g = np.stack(self.goals) if self.goals else np.zeros((0, self.n, self.model.nx))
        return x, u, g

    def judge(self) -> dict:
        """The world's verdict: success, how the episode ended, safety, makespan, cost, fallbacks
        and the task's own metrics (the keys of summary.json that only the sim can tell)."""
        sc = self.sc
        x, u, _ = self.trajectories()
        tm = self.task.metrics()
        safety = self.safety.summary(self._stuck())
        if safety["deadlocks"] and "deadlocks" not in tm:
            tm = {**tm, "deadlocks": safety["deadlocks"]}
        return {
            "success": bool(self.task.done and not self.collisions and tm.get("deadlocks", 0) == 0),
            "end": self.reason,
            "collisions": len(self.collisions),
            "collision_pairs": sorted(self.collisions),
            "contacts": self.contacts,
            "min_separation": self.min_sep,
            "makespan_s": self.task.makespan,
            "sim_time_s": float(self.sim.time),
            "steps": self.step,
            "goal_errors": np.linalg.norm(self.states[:, self.pos] - self.task.goals[:, self.pos], axis=1).tolist(),
            "cost": float(sum(sc.cost(self.task.goals[i]).value(x[i], u[i]) for i in range(sc.n))) if self.us else None,
            "fallbacks": self.fallbacks,
            "fallbacks_by_robot": self.fallbacks_by_robot.tolist(),
            "missing_commands": self.missing,
            "safety": safety,
            **tm,
        }

    def _stuck(self) -> list[int]:
        """Robots the safety filter held short of their goal until the time limit: not at the goal
        at the end, slower than 5 cm/s, and filtered in most of the last 2 s of steps."""
        if self.reason != "time limit":
            return []
        window = max(1, round(2.0 / self.model.dt))
        err = np.linalg.norm(self.states[:, self.pos] - self.task.goals[:, self.pos], axis=1)
        speed = np.linalg.norm(self.model.kinematics(self.states)[1], axis=-1)
        recent = self.safety.recent_interventions(self.step, window)
        return [i for i in range(self.n) if err[i] > self.sc.goal_tol and speed[i] < 0.05 and recent[i] >= window // 2]

    def shutdown(self) -> None:
        self.sim.shutdown()
