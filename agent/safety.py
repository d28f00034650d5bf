"""A per-robot safety filter between the plan's first command and the robot: a decentralised
discrete-time barrier certificate on the braking gap, with shared responsibility, and braking
when it has no solution.

The barrier of robot i and a robot j it senses is the gap that is left if both brake now,

    h_ij = |p_i - p_j| - D_s - b_i - b_j,    b_i = max(0, -n.v_i) |v_i| / (2 a_i),

n the unit vector from j to i, a_i the deceleration robot i's fallback is sure of (a share
`brake` of the model's), D_s = r_min + `buffer`. h_ij >= 0 keeps the centres D_s apart and
leaves the pair room to stop. The filter asks of the command u_i (Wang, Ames & Egerstedt,
T-RO 2017, in discrete time) h_ij(next) >= (1 - gamma) h_ij(now) with the responsibility
shared: robot i answers for the decrease its own motion causes (j held where it is), at most
half of gamma h_ij, and j, running the same filter on the same sensed states, for its own.
Where no input meets that, it asks no more than braking gives. It changes the command as
little as it can (a small QP in the input, range-scaled, over a few linearisations of the true
one-step model), leaves a command that already satisfies every pair untouched, and brakes
(the model's fallback) when the QP has no solution. It sees only sensed current states (the sim's state
message: on-board sensing, not delayed by the network), never the neighbours' stale plans.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from swarm.core.errors import ConfigError

__all__ = ["BRAKE", "FILTER", "PASS", "SAFETY_MODES", "SafetyConfig", "SafetyFilter", "SafetyOutcome", "make_filter", "outcome_fields", "outcome_of", "safe_command"]

SAFETY_MODES = ("off", "on")
PASS, FILTER, BRAKE = "pass", "filter", "brake"  # what the filter did to a command
# the QP asks a little more than the barrier needs (_TIGHTEN) so that the true model, checked
# after each linearisation, meets it within _TOL despite the solver's own tolerance
_TIGHTEN, _TOL = 1e-6, 1e-9


@dataclass(frozen=True)
class SafetyConfig:
    """The filter's parameters, shared by every method, scenario and robot model (chosen once:
    scripts/sweep_safety.py, docs/sweeps/safety.md)."""

    enabled: bool = False
    buffer: float = 0.05  # m over r_min that the barrier keeps
    gamma: float = 0.6  # share of the barrier a step may use up, (0, 1]
    brake: float = 0.8  # share of the model's braking deceleration the barrier counts on, (0, 1]
    radius: float = 4.0  # m: robots farther than this are not sensed
    sqp_steps: int = 8  # linearisations of the one-step model per filtered command (at most)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.buffer) and self.buffer >= 0):
            raise ConfigError("safety.buffer", self.buffer, ">= 0 m")
        if not 0 < self.gamma <= 1:
            raise ConfigError("safety.gamma", self.gamma, "in (0, 1]")
        if not 0 < self.brake <= 1:
            raise ConfigError("safety.brake", self.brake, "in (0, 1]")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ConfigError("safety.radius", self.radius, "> 0 m")
        if self.sqp_steps < 1:
            raise ConfigError("safety.sqp_steps", self.sqp_steps, ">= 1")

    @classmethod
    def of(cls, mode: str) -> SafetyConfig:
        """The config of `--safety on|off`."""
        if mode not in SAFETY_MODES:
            raise ConfigError("--safety", mode, f"one of {', '.join(SAFETY_MODES)}")
        return cls(enabled=mode == "on")


@dataclass(frozen=True)
class SafetyOutcome:
    u: np.ndarray  # the command to apply
    mode: str  # PASS (unchanged), FILTER (changed by the QP), BRAKE (no solution: the fallback)
    delta: float  # |u - u_nom|, range-scaled (each input divided by its range)
    ms: float  # CPU time of the filter
    h_min: float  # the smallest barrier value over the sensed robots now (inf: none sensed)

    @property
    def intervened(self) -> bool:
        return self.mode != PASS


class SafetyFilter:
    """The filter of one robot model: `filter(i, states, u_nom)` for robot i among sensed states."""

    def __init__(self, model, r_min: float, cfg: SafetyConfig) -> None:
        self.model, self.cfg = model, cfg
        self.d_safe = float(r_min) + cfg.buffer
        self.decel = cfg.brake * float(model.brake_decel)
        self.lo, self.hi = np.asarray(model.u_min, float), np.asarray(model.u_max, float)
        span = self.hi - self.lo
        self.scale = np.where(np.isfinite(span) & (span > 0), span, 1.0)

    # ---- the barrier ------------------------------------------------------------------------------
    def barrier(self, xi: np.ndarray, xj: np.ndarray) -> np.ndarray:
        """h of states xi (..., nx) against states xj (m, nx), shape (..., m): the gap left if
        both brake now."""
        pi, vi = self.model.kinematics(xi)
        pj, vj = self.model.kinematics(xj)
        dp = pi[..., None, :] - pj
        d = np.linalg.norm(dp, axis=-1)
        n = dp / np.maximum(d, 1e-9)[..., None]
        close_i = np.maximum(-np.sum(n * vi[..., None, :], axis=-1), 0.0) * np.linalg.norm(vi, axis=-1)[..., None]
        close_j = np.maximum(np.sum(n * vj, axis=-1), 0.0) * np.linalg.norm(vj, axis=-1)
        return d - self.d_safe - (close_i + close_j) / (2 * self.decel)

    def _next(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The one-step model on a batch: x (nx,) or (m, nx), u (m, nu)."""
        m = self.model
        if m.linear:
            return x @ m.A.T + u @ m.B.T
        return np.asarray(m.step(np.broadcast_to(x, (len(u), m.nx)), u), float)

    # ---- the filter -------------------------------------------------------------------------------
    def filter(self, i: int, states: np.ndarray, u_nom: np.ndarray) -> SafetyOutcome:
        t0 = time.perf_counter()
        states = np.asarray(states, float)
        u_nom = np.clip(np.asarray(u_nom, float), self.lo, self.hi)
        xi = states[i]
        others = np.delete(states, i, axis=0)
        if len(others):
            pos = self.model.kinematics(others)[0] - self.model.kinematics(xi)[0]
            others = others[np.linalg.norm(pos, axis=-1) <= self.cfg.radius]
        if not len(others):
            return SafetyOutcome(u_nom, PASS, 0.0, 1e3 * (time.perf_counter() - t0), math.inf)
        h_now = self.barrier(xi, others)
        # robot i's share: the decrease its own motion causes, the sensed robots held where they
        # are (their own motion is theirs to answer for, with the same filter on the same sensed
        # states); together the pair loses at most gamma h per step. A robot at rest owes
        # nothing, one closing in owes all of its closing. Below zero (model error, or a start
        # inside the buffer) a robot must not make the pair worse by its own motion, but is not
        # asked to gain in one step what no input can give (a car at rest cannot move in one step)
        need = h_now - 0.5 * self.cfg.gamma * np.maximum(h_now, 0.0)

        def h_of(u: np.ndarray) -> np.ndarray:
            """h for inputs u (b, nu) of robot i, the others where they are now, shape (b, m)."""
            return self.barrier(self._next(xi, u), others)

        # never asked for more than braking gives: where the barrier cannot be met (too close to
        # stop in time, or the model's error), the command must do as well as braking would
        u_brake = np.clip(np.asarray(self.model.fallback(xi), float), self.lo, self.hi)
        need = np.minimum(need, h_of(u_brake[None])[0])

        if np.all(h_of(u_nom[None])[0] >= need):
            return SafetyOutcome(u_nom, PASS, 0.0, 1e3 * (time.perf_counter() - t0), float(h_now.min()))
        u = u_nom.copy()
        best = None
        for _ in range(self.cfg.sqp_steps):
            cand = self._qp(u, u_nom, h_of, need)
            if cand is None:
                break
            u = cand
            if np.all(h_of(u[None])[0] >= need - _TOL):
                best = u
                break
        if best is None:
            u, mode = u_brake, BRAKE
        else:
            u, mode = best, FILTER
        delta = float(np.linalg.norm((u - u_nom) / self.scale))
        return SafetyOutcome(u, mode, delta, 1e3 * (time.perf_counter() - t0), float(h_now.min()))

    def _qp(self, u: np.ndarray, u_nom: np.ndarray, h_of, need: np.ndarray) -> np.ndarray | None:
        """min |(v - u_nom)/scale|^2 s.t. h(u) + J (v - u) >= need, lo <= v <= hi (J: forward
        differences of the true one-step model); None when it has no solution."""
        import piqp  # here, not at the top: a run without the filter never loads it
        e = 1e-6 * self.scale
        H = h_of(np.vstack([u, u + np.diag(e)]))  # (1 + nu, m): u, then each input nudged
        h0 = H[0]
        J = ((H[1:] - h0) / e[:, None]).T
        w = 1.0 / self.scale**2
        P = np.diag(2 * w)
        c = -2 * w * u_nom
        # G v <= h_u  with  G = -J,  h_u = h0 - J u - need
        G = np.asfortranarray(-J)
        hu = h0 - J @ u - need - _TIGHTEN
        s = piqp.DenseSolver()
        s.settings.verbose = False
        s.setup(np.asfortranarray(P), c, None, None, G, None, hu, self.lo.copy(), self.hi.copy())
        status = s.solve()
        if status != piqp.PIQP_SOLVED:
            return None
        return np.clip(np.array(s.result.x, float), self.lo, self.hi)


def make_filter(cfg: SafetyConfig, model, r_min: float) -> SafetyFilter | None:
    """The filter of a run's robots, or None when the run has it off."""
    return SafetyFilter(model, r_min, cfg) if cfg.enabled else None


def safe_command(flt: SafetyFilter | None, i: int, states: np.ndarray, u_nom: np.ndarray, ok: bool) -> tuple[np.ndarray, SafetyOutcome | None]:
    """What robot i sends: its plan's first input, through the filter when the run has one and the
    local solve succeeded (a failed solve gets the sim's fallback, which brakes anyway). Both
    runtimes call this with the sensed states of the step, so they send the same command."""
    if flt is None or not ok:
        return np.asarray(u_nom, float), None
    out = flt.filter(i, states, u_nom)
    return out.u, out


def outcome_fields(out: SafetyOutcome | None, u_nom: np.ndarray) -> dict:
    """The filter's part of a command message (none when it is off)."""
    if out is None:
        return {}
    return {"u_nom": np.asarray(u_nom, float), "safety": out.mode, "safety_delta": out.delta, "safety_ms": out.ms}


def outcome_of(payload: dict) -> SafetyOutcome | None:
    """The SafetyOutcome a command message reports (None: sent without the filter)."""
    mode = payload.get("safety")
    if mode not in (PASS, FILTER, BRAKE):
        return None
    return SafetyOutcome(np.asarray(payload["u"], float), mode, float(payload.get("safety_delta", 0.0)), float(payload.get("safety_ms", 0.0)), math.nan)
