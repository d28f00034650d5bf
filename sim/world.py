"""The PyBullet world: robots as primitive bodies, scenery as static bodies, real contacts.

Each control step the commanded input is held for dt; over the physics sub-steps the
robot's own model gives the velocity it drives with, PyBullet moves the bodies and
resolves contacts, and the observed pose is read back from PyBullet. Gravity is off:
cars live in the plane at a fixed height, the drones' linear model is about hover.
"""

from __future__ import annotations

import numpy as np

from agent.models import DynamicsModel
from sim.scenarios.mpc import MPCScenario

__all__ = ["PyBulletWorld"]

CAR_HALF = (0.2, 0.1, 0.08)  # box; half diagonal 0.22 m < r_min/2
DRONE_RADIUS = 0.15
Z_CAR = 0.08


def _colour(i: int, n: int) -> list[float]:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(i / max(n, 1), 0.75, 0.9)
    return [r, g, b, 1.0]


class PyBulletWorld:
    """SimBackend on PyBullet (DIRECT by default, a window with gui=True)."""

    def __init__(self, scenario: MPCScenario, gui: bool = False, substeps: int = 5) -> None:
        import pybullet as p

        self.p = p
        self.sc = scenario
        self.model: DynamicsModel = scenario.model
        self.dt = self.model.dt
        self.substeps = substeps
        self.cid = p.connect(p.GUI if gui else p.DIRECT)
        p.setGravity(0, 0, 0, physicsClientId=self.cid)
        p.setTimeStep(self.dt / substeps, physicsClientId=self.cid)
        self.planar = len(self.model.pos_idx) == 2  # on the ground; otherwise in space
        self.heading = self.model.heading_idx  # the yaw of the body, when the model has one
        self.bodies: list[int] = []
        self.goal_markers: list[int] = []
        self.static: list[int] = []
        self._build()
        self.time = 0.0
        self._x = np.array(scenario.x0, float)
        self.reset(scenario.x0)

    def _build(self) -> None:
        p, cid, n = self.p, self.cid, self.sc.n
        ground = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        self.static.append(p.createMultiBody(0, ground, -1, [0, 0, -0.001], physicsClientId=cid))
        for b in self.sc.boxes:
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=b.half, physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=b.half, rgbaColor=b.color, physicsClientId=cid)
            self.static.append(p.createMultiBody(0, col, vis, b.center, physicsClientId=cid))
        for i in range(n):
            c = _colour(i, n)
            if self.model.shape == "car":
                col = p.createCollisionShape(p.GEOM_BOX, halfExtents=CAR_HALF, physicsClientId=cid)
                vis = p.createVisualShapeArray(
                    shapeTypes=[p.GEOM_BOX, p.GEOM_BOX],
                    halfExtents=[CAR_HALF, [0.05, 0.05, 0.09]],
                    rgbaColors=[c, [0.1, 0.1, 0.1, 1.0]],
                    visualFramePositions=[[0, 0, 0], [0.15, 0, 0.01]],
                    physicsClientId=cid,
                )
            else:
                col = p.createCollisionShape(p.GEOM_SPHERE, radius=DRONE_RADIUS, physicsClientId=cid)
                vis = p.createVisualShape(p.GEOM_SPHERE, radius=DRONE_RADIUS, rgbaColor=c, physicsClientId=cid)
            body = p.createMultiBody(1.0, col, vis, [0, 0, Z_CAR], physicsClientId=cid)
            p.changeDynamics(body, -1, linearDamping=0, angularDamping=0, lateralFriction=0.0, restitution=0.0, physicsClientId=cid)
            self.bodies.append(body)
            gvis = p.createVisualShape(p.GEOM_SPHERE if not self.planar else p.GEOM_CYLINDER, radius=0.12, length=0.01, rgbaColor=[c[0], c[1], c[2], 0.5], physicsClientId=cid)
            self.goal_markers.append(p.createMultiBody(0, -1, gvis, [0, 0, 0], physicsClientId=cid))
        self.show_goals(self.sc.goals)

    def _pose(self, x: np.ndarray) -> tuple[list[float], list[float]]:
        pos = [float(x[k]) for k in self.model.pos_idx]
        if self.planar:
            yaw = float(x[self.heading]) if self.heading is not None else 0.0
            return [*pos, Z_CAR], list(self.p.getQuaternionFromEuler([0, 0, yaw]))
        return pos, [0.0, 0.0, 0.0, 1.0]

    def show_goals(self, goals: np.ndarray) -> None:
        for i, m in enumerate(self.goal_markers):
            g = goals[i]
            pos = [float(g[0]), float(g[1]), 0.005 if self.planar else float(g[2])]
            self.p.resetBasePositionAndOrientation(m, pos, [0, 0, 0, 1], physicsClientId=self.cid)

    def reset(self, x0: np.ndarray) -> None:
        self._x = np.array(x0, float)
        for i, b in enumerate(self.bodies):
            pos, orn = self._pose(self._x[i])
            self.p.resetBasePositionAndOrientation(b, pos, orn, physicsClientId=self.cid)
            self.p.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0], physicsClientId=self.cid)
        self.time = 0.0

    def step(self, u: np.ndarray) -> None:
        p, cid = self.p, self.cid
        u = np.clip(u, self.model.u_min, self.model.u_max)
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            nxt = self.model.motion(self._x, u, h, substeps=2)
            vel = (nxt - self._x) / h
            pi, hi = list(self.model.pos_idx), self.heading
            for i, b in enumerate(self.bodies):
                v = [float(c) for c in vel[i, pi]]
                if self.planar:
                    p.resetBaseVelocity(b, [*v, 0.0], [0.0, 0.0, float(vel[i, hi]) if hi is not None else 0.0], physicsClientId=cid)
                else:
                    p.resetBaseVelocity(b, v, [0.0, 0.0, 0.0], physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
            self._x = nxt
            self._read_back()
        self.time += self.dt

    def _read_back(self) -> None:
        """PyBullet is the truth for poses (contacts push bodies); speeds follow the model."""
        p, cid = self.p, self.cid
        pi, h = list(self.model.pos_idx), self.heading
        for i, b in enumerate(self.bodies):
            pos, orn = p.getBasePositionAndOrientation(b, physicsClientId=cid)
            if self.planar:
                yaw = p.getEulerFromQuaternion(orn)[2] if h is not None else 0.0
                self._x[i, pi[0]], self._x[i, pi[1]] = pos[0], pos[1]
                if h is not None:  # keep the continuous heading (no wrap) close to the model's
                    self._x[i, h] = self._x[i, h] + np.arctan2(np.sin(yaw - self._x[i, h]), np.cos(yaw - self._x[i, h]))
                p.resetBasePositionAndOrientation(b, [pos[0], pos[1], Z_CAR], p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=cid)
            else:
                self._x[i, pi] = pos
                p.resetBasePositionAndOrientation(b, pos, [0, 0, 0, 1], physicsClientId=cid)

    def states(self) -> np.ndarray:
        return self._x.copy()

    def contacts(self) -> set[tuple[int, int]]:
        """Pairs of robots whose bodies touch (a real contact, not a distance test)."""
        out = set()
        idx = {b: i for i, b in enumerate(self.bodies)}
        for c in self.p.getContactPoints(physicsClientId=self.cid):
            a, b = idx.get(c[1]), idx.get(c[2])
            if a is not None and b is not None and a != b:
                out.add((min(a, b), max(a, b)))
        return out

    def render(self, width: int = 480, height: int = 360) -> np.ndarray:
        """An RGB frame from above (TinyRenderer, works without a screen)."""
        p = self.p
        R = float(np.abs(self.sc.x0[:, :2]).max()) + 1.5
        view = p.computeViewMatrix([0, -0.6 * R, 2.2 * R], [0, 0, 0], [0, 1, 0], physicsClientId=self.cid)
        proj = p.computeProjectionMatrixFOV(50, width / height, 0.1, 10 * R, physicsClientId=self.cid)
        img = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=self.cid)
        return np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))[:, :, :3]

    def shutdown(self) -> None:
        if self.cid is not None:
            try:
                self.p.disconnect(physicsClientId=self.cid)
            except Exception:  # already gone: shutdown is idempotent
                pass
            self.cid = None
