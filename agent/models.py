"""Dynamics models: discrete (A, B) or a linearisation about a reference, and input limits.

Every model is x_{k+1} = A_k x_k + B_k u_k + c_k over a horizon; linear models have
constant A, B and c = 0, the Dubins car is linearised about a reference trajectory.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from swarm.core import registry
from swarm.core.errors import ConfigError

__all__ = [
    "DynamicsModel",
    "DoubleIntegrator2D",
    "DubinsCar",
    "Drone3D",
    "make_model",
]


class DynamicsModel(Protocol):
    """What the local QP, the safety filter and the sims need of a robot's dynamics.

    Besides the dynamics, a model says how it is shown, so that no sim, scene or plot asks for
    it by name: `pos_idx` (2 entries: planar, 3: in space), `heading_idx` (the state index of
    a heading angle, None when the robot has none), `vel_idx` (the state indices of a velocity,
    None when it has none) and `shape` ("car": a box along its heading, "disc", "sphere")."""

    name: str
    nx: int
    nu: int
    dt: float
    pos_idx: tuple[int, ...]
    heading_idx: int | None
    vel_idx: tuple[int, ...] | None
    shape: str
    linear: bool

    @property
    def u_min(self) -> np.ndarray: ...

    @property
    def u_max(self) -> np.ndarray: ...

    @property
    def x_min(self) -> np.ndarray: ...

    @property
    def x_max(self) -> np.ndarray: ...

    def linearize(self, x_ref: np.ndarray, u_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, c) of shapes (..., K, nx, nx), (..., K, nx, nu), (..., K, nx) about x_ref (..., K+1, nx),
        u_ref (..., K, nu); leading dimensions (copies) are independent references."""
        ...

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The model's own next state (the discrete dynamics the QP plans with, not a linearisation)."""
        ...

    def motion(self, x: np.ndarray, u: np.ndarray, h: float, substeps: int = 10) -> np.ndarray:
        """The robots' true motion over h seconds under a zero-order-hold input: x (N, nx), u (N, nu)
        (what the sims integrate; a nonlinear model integrates its continuous dynamics in `substeps`)."""
        ...

    def fallback(self, x: np.ndarray) -> np.ndarray:
        """The safety input applied when the robot has no feasible plan."""
        ...

    def reanchor(self, x0: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A reference (x, u) for the next MPC step that starts at the observed state x0."""
        ...

    def kinematics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity vectors of states x (..., nx): what the safety filter reasons on."""
        ...

    @property
    def brake_decel(self) -> float:
        """The deceleration (m/s^2) the fallback input is sure to deliver along the velocity."""
        ...


def _check_dt(dt: float) -> None:
    if not (np.isfinite(dt) and dt > 0):
        raise ConfigError("dt", dt, "a positive finite number of seconds")


class _LinearModel:
    """Shared code of the time-invariant models (A, B constant, c = 0)."""

    A: np.ndarray
    B: np.ndarray
    heading_idx = None

    def motion(self, x: np.ndarray, u: np.ndarray, h: float, substeps: int = 10) -> np.ndarray:
        """Exact over h: the model's own (A, B) at h (its closed form at dt = h)."""
        if h == self.dt:
            A, B = self.A, self.B
        else:
            subs = self.__dict__.setdefault("_at", {})
            if h not in subs:
                m = type(self)(h)
                subs[h] = (m.A, m.B)
            A, B = subs[h]
        return x @ A.T + u @ B.T

    def linearize(self, x_ref: np.ndarray, u_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lead = u_ref.shape[:-1]  # (..., K)
        A = np.broadcast_to(self.A, (*lead, *self.A.shape))
        B = np.broadcast_to(self.B, (*lead, *self.B.shape))
        return A, B, np.zeros((*lead, self.A.shape[0]))

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.A @ x + self.B @ u

    def reanchor(self, x0: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Linear dynamics need no consistent reference: only the first knot moves to x0."""
        X = np.array(x_ref, float)
        X[0] = x0
        return X, np.array(u_ref, float)


class DoubleIntegrator2D(_LinearModel):
    """Planar double integrator, state (px, py, vx, vy), input (ax, ay), exact zero-order hold."""

    name = "double_integrator_2d"
    vel_idx = (2, 3)
    shape = "disc"
    nx = 4
    nu = 2
    pos_idx = (0, 1)
    linear = True

    def __init__(self, dt: float = 0.075, a_max: float = 4.0, v_max: float = np.inf) -> None:
        _check_dt(dt)
        if not a_max > 0:
            raise ConfigError("a_max", a_max, "> 0")
        I2 = np.eye(2)
        A = np.block([[I2, dt * I2], [np.zeros((2, 2)), I2]])
        B = np.vstack([0.5 * dt**2 * I2, dt * I2])
        self.A, self.B = A, B
        self.dt = dt
        self.a_max = a_max
        self.v_max = v_max

    def fallback(self, x: np.ndarray) -> np.ndarray:
        """Brake as hard as allowed: the safety input when no feasible plan exists."""
        return np.clip(-x[2:4] / self.dt, -self.a_max, self.a_max)

    def kinematics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x[..., 0:2], x[..., 2:4]

    @property
    def brake_decel(self) -> float:
        return self.a_max  # per axis: at least a_max along the velocity

    @property
    def u_min(self) -> np.ndarray:
        return -np.full(2, self.a_max)

    @property
    def u_max(self) -> np.ndarray:
        return np.full(2, self.a_max)

    @property
    def x_min(self) -> np.ndarray:
        return np.array([-np.inf, -np.inf, -self.v_max, -self.v_max])

    @property
    def x_max(self) -> np.ndarray:
        return np.array([np.inf, np.inf, self.v_max, self.v_max])


class Drone3D(_LinearModel):
    """Linear 3D drone with 9 states and 6 inputs (the paper's dimensions; it cites GCBF+).

    State (p, v, a) in R^9: position, velocity and the acceleration the attitude loop
    delivers. Input (j, f) in R^6: j is the commanded jerk (the rate at which tilt and
    collective thrust change the acceleration), f is a small direct force per unit mass
    acting on the velocity (fast thrust-vector correction). Continuous time
        p' = v,   v' = a + f,   a' = j,
    discretised with an exact zero-order hold (the matrix exponential of a nilpotent
    block is a finite series). The model keeps the acceleration as a state so that the
    plan is smooth enough for a real attitude controller, and the direct channel f keeps
    the system responsive; both are bounded separately.
    """

    name = "drone_3d"
    vel_idx = (3, 4, 5)
    shape = "sphere"
    nx = 9
    nu = 6
    pos_idx = (0, 1, 2)
    linear = True

    def __init__(self, dt: float = 0.075, j_max: float = 20.0, f_max: float = 2.0, v_max: float = 3.0, a_max: float = 5.0) -> None:
        _check_dt(dt)
        I3 = np.eye(3)
        Z3 = np.zeros((3, 3))
        A = np.block([[I3, dt * I3, dt**2 / 2 * I3], [Z3, I3, dt * I3], [Z3, Z3, I3]])
        B = np.block([[dt**3 / 6 * I3, dt**2 / 2 * I3], [dt**2 / 2 * I3, dt * I3], [dt * I3, Z3]])
        self.A, self.B = A, B
        self.dt = dt
        self.j_max, self.f_max, self.v_max, self.a_max = j_max, f_max, v_max, a_max

    def fallback(self, x: np.ndarray) -> np.ndarray:
        """Brake: drive the acceleration and the velocity to zero as fast as the limits allow."""
        v, a = x[3:6], x[6:9]
        j = np.clip((-v / 0.5 - a) / self.dt, -self.j_max, self.j_max)
        f = np.clip(-v / self.dt, -self.f_max, self.f_max)
        return np.concatenate([j, f])

    def kinematics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x[..., 0:3], x[..., 3:6]

    @property
    def brake_decel(self) -> float:
        return self.f_max  # the direct channel acts at once; the attitude loop's share comes on top

    @property
    def u_min(self) -> np.ndarray:
        return -self.u_max

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.j_max] * 3 + [self.f_max] * 3)

    @property
    def x_min(self) -> np.ndarray:
        return -self.x_max

    @property
    def x_max(self) -> np.ndarray:
        return np.array([np.inf] * 3 + [self.v_max] * 3 + [self.a_max] * 3)


class DubinsCar:
    """Dubins car with speed state: x = (px, py, theta, v), u = (a, omega).

    Continuous dynamics px' = v cos(theta), py' = v sin(theta), theta' = omega, v' = a,
    discretised with the explicit Euler step used by the MPC; `linearize` gives the
    first-order Taylor expansion of that step about a reference (x_ref, u_ref).
    """

    name = "dubins"
    nx = 4
    nu = 2
    pos_idx = (0, 1)
    heading_idx = 2
    vel_idx = None  # a speed along the heading, not a velocity vector
    shape = "car"
    linear = False
    # the linearisation is trusted within 0.3 rad of the reference heading per SQP step
    trust_region = ((2, 0.3),)

    def __init__(
        self, dt: float = 0.075, a_max: float = 2.0, omega_max: float = 2.0, v_min: float = 0.0, v_max: float = 1.5
    ) -> None:
        _check_dt(dt)
        if not v_max > v_min:
            raise ConfigError("v_max", v_max, f"> v_min={v_min}")
        self.dt = dt
        self.a_max, self.omega_max, self.v_min, self.v_max = a_max, omega_max, v_min, v_max

    def fallback(self, x: np.ndarray) -> np.ndarray:
        """The paper's safety manoeuvre: maximum deceleration, zero turn rate."""
        return np.array([-self.a_max if x[3] > 0 else 0.0, 0.0])

    def kinematics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        th, v = x[..., 2], x[..., 3]
        return x[..., 0:2], np.stack([v * np.cos(th), v * np.sin(th)], axis=-1)

    @property
    def brake_decel(self) -> float:
        return self.a_max  # along the heading, which is the velocity

    def reanchor(self, x0: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A reference that starts at the observed x0 and obeys the dynamics and limits.

        The shifted plan of the last step is rolled out again from x0 (inputs clipped so
        the speed stays in bounds); the heading of x0 is unwrapped next to the plan's. The
        linearisation about this reference is exact at the reference, so the reference
        itself satisfies the linearised dynamics and the trust region: a QP that starts
        from it is never infeasible for want of a consistent warm start.
        """
        x0 = np.array(x0, float)
        x0[2] = x_ref[0, 2] + np.arctan2(np.sin(x0[2] - x_ref[0, 2]), np.cos(x0[2] - x_ref[0, 2]))
        K = len(u_ref)
        U = np.clip(np.array(u_ref, float), self.u_min, self.u_max)
        # the rollout of `step` on Python floats, operation for operation (the same IEEE
        # results; min(max(.)) is np.clip on scalars): a numpy call per scalar cost 10x more
        dt, lo, hi = self.dt, self.v_min, self.v_max
        acc, om = U[:, 0].tolist(), U[:, 1].tolist()
        px, py, th, v = x0.tolist()
        rows = [(px, py, th, v)]
        for k in range(K):
            vc = min(max(v, lo), hi)
            a = min(max(acc[k], (lo - vc) / dt), (hi - vc) / dt)
            acc[k] = a
            px, py, th, v = px + dt * (v * float(np.cos(th))), py + dt * (v * float(np.sin(th))), th + dt * om[k], v + dt * a
            v = min(max(v, lo), hi)
            rows.append((px, py, th, v))
        U[:, 0] = acc
        return np.array(rows), U

    def steer_guess(self, x0: np.ndarray, goal: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
        """A reference towards a new goal: turn at up to omega_max onto the bearing of the goal,
        speed up to v_max once within 0.3 rad of it (braking before), re-anchored like a plan.

        Needed because the linearisation about a standing car (v = 0) has no position
        sensitivity to the heading (d px'/d theta = -v sin theta = 0): a car at rest facing
        away from its goal sees no first-order way to get there, and its QP keeps it standing.
        """
        dt = self.dt
        x = np.array(x0, float)
        u = np.zeros((K, 2))
        for k in range(K):
            e = float(np.arctan2(goal[1] - x[1], goal[0] - x[0]) - x[2])
            e = float(np.arctan2(np.sin(e), np.cos(e)))
            v_to = self.v_max if abs(e) < 0.3 else 0.0
            u[k] = np.clip([(v_to - x[3]) / dt, e / dt], self.u_min, self.u_max)
            x = self.step(x, u[k])
            x[3] = min(max(x[3], self.v_min), self.v_max)
        return self.reanchor(x0, np.tile(np.asarray(x0, float), (K + 1, 1)), u)

    @property
    def u_min(self) -> np.ndarray:
        return np.array([-self.a_max, -self.omega_max])

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.a_max, self.omega_max])

    @property
    def x_min(self) -> np.ndarray:
        return np.array([-np.inf, -np.inf, -np.inf, self.v_min])

    @property
    def x_max(self) -> np.ndarray:
        return np.array([np.inf, np.inf, np.inf, self.v_max])

    def pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """Structural non-zeros of (A_k, B_k), fixed whatever the reference."""
        amask = np.eye(4, dtype=bool)
        amask[0, 2] = amask[0, 3] = amask[1, 2] = amask[1, 3] = True
        bmask = np.zeros((4, 2), dtype=bool)
        bmask[3, 0] = bmask[2, 1] = True
        return amask, bmask

    def _f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        th, v = x[..., 2], x[..., 3]
        return np.stack([v * np.cos(th), v * np.sin(th), u[..., 1], u[..., 0]], axis=-1)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return x + self.dt * self._f(x, u)

    def motion(self, x: np.ndarray, u: np.ndarray, h: float, substeps: int = 10) -> np.ndarray:
        """The continuous dynamics integrated by RK4 over h, the speed held within its bounds."""
        dt = h / substeps
        f = self._f
        for _ in range(substeps):
            k1 = f(x, u)
            k2 = f(x + 0.5 * dt * k1, u)
            k3 = f(x + 0.5 * dt * k2, u)
            k4 = f(x + dt * k3, u)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            x[:, 3] = np.clip(x[:, 3], self.v_min, self.v_max)
        return x

    def linearize(self, x_ref: np.ndarray, u_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lead, K = u_ref.shape[:-2], u_ref.shape[-2]
        xr = x_ref[..., :K, :]
        th, v = xr[..., 2], xr[..., 3]
        dt = self.dt
        A = np.tile(np.eye(4), (*lead, K, 1, 1))
        A[..., 0, 2] = -dt * v * np.sin(th)
        A[..., 0, 3] = dt * np.cos(th)
        A[..., 1, 2] = dt * v * np.cos(th)
        A[..., 1, 3] = dt * np.sin(th)
        B = np.zeros((*lead, K, 4, 2))
        B[..., 3, 0] = dt
        B[..., 2, 1] = dt
        f_ref = self.step(xr, u_ref)
        c = f_ref - np.einsum("...kij,...kj->...ki", A, xr) - np.einsum("...kij,...kj->...ki", B, u_ref)
        return A, B, c


def make_model(name: str, dt: float) -> DynamicsModel:
    """The registered model `name` (swarm/core/registry.py, kind "model": the three above, then
    installed plug-ins) with its default limits; a model factory is `factory(dt)`."""
    return registry.make("model", name, dt, what="model")
