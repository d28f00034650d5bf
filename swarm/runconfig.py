"""The configuration of one deployed run, as carried by the control message to every agent.

A joining agent knows nothing but the router and the run id: it learns the problem, the
method, the delay model and the clock (epoch, period, phase deadlines) from here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from agent.admm import ADMMConfig
from bridge.delay import DelayConfig
from sim.scenarios.trajopt import CircleSwapConfig
from swarm.errors import ConfigError
from swarm.plan import PlanConfig, to_jsonable

__all__ = ["Phases", "SimOptions", "plan_config_to_dict", "plan_config_from_dict", "mpc_setup_to_dict", "mpc_setup_from_dict", "is_mpc_setup"]


@dataclass(frozen=True)
class Phases:
    """Deadlines inside one period, as fractions of T: the global update starts at the latest
    at `global_at`, the dual update at `dual_at` (earlier when every fresh message is in).
    `solve_by`: the local solves stop at this fraction with the solver's current iterate
    (an inexact local step, counted as capped), so that a slow solve does not make its
    agent late; None lets every solve run to convergence, however long it takes."""

    global_at: float = 0.7
    dual_at: float = 0.9
    solve_by: float | None = None

    def __post_init__(self) -> None:
        if not (0.0 < self.global_at < self.dual_at < 1.0):
            raise ConfigError("phases", (self.global_at, self.dual_at), "0 < global_at < dual_at < 1")
        if self.solve_by is not None and not (0.0 < self.solve_by <= self.global_at):
            raise ConfigError("solve_by", self.solve_by, f"a fraction of the period in (0, global_at = {self.global_at}], or None")

    def as_list(self) -> list[float]:
        return [self.global_at, self.dual_at] + ([self.solve_by] if self.solve_by is not None else [])


@dataclass(frozen=True)
class SimOptions:
    """How the sim process paces an MPC run (carried to the sim and the agents on setup).

    Lock-step (default): a step ends when every live agent's command is in, at the latest
    `cmd_timeout_s` after the step's last iteration should have ended; a robot without a
    command then gets its fallback. Realtime: a step every dt of wall time; whatever command
    is newest is applied, a robot without a new one gets its fallback (counted as late).
    `lead_ms`: from publishing a step's state to the start of its first ADMM iteration
    (delivery and re-basing must fit)."""

    realtime: bool = False
    cmd_timeout_s: float = 5.0
    lead_ms: float = 5.0

    def __post_init__(self) -> None:
        if not self.cmd_timeout_s > 0:
            raise ConfigError("cmd_timeout", self.cmd_timeout_s, "> 0 s")
        if not 0 <= self.lead_ms <= 10_000:
            raise ConfigError("lead_ms", self.lead_ms, "[0, 10000] ms")


def is_mpc_setup(d: dict) -> bool:
    return isinstance(d, dict) and "mpc" in d


def mpc_setup_to_dict(cfg, sim: SimOptions) -> dict:
    """The setup of an MPC run: swarm.mpc.MPCConfig and the sim's pacing."""
    return to_jsonable({"mpc": cfg, "sim": sim})


def mpc_setup_from_dict(d: dict):
    """Inverse of `mpc_setup_to_dict`: (MPCConfig, SimOptions), validated on construction."""
    from swarm.mpc import MPCConfig

    if not is_mpc_setup(d):
        raise ConfigError("config", d, "a map with an 'mpc' entry")
    mpc = _build(MPCConfig, d["mpc"], "mpc")
    return mpc, _build(SimOptions, d.get("sim", {}), "sim")


def plan_config_to_dict(cfg: PlanConfig) -> dict:
    return to_jsonable({"scenario": cfg.scenario, "admm": cfg.admm, "delay": cfg.delay, "iterations": cfg.iterations, "goal_tol": cfg.goal_tol})


def _nested(cls) -> dict:
    """Fields of dataclass `cls` whose default is itself a dataclass: name -> that class."""
    out = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None
        )
        if dataclasses.is_dataclass(default):
            out[f.name] = type(default)
    return out


def _build(cls, d: dict, name: str):
    """`cls` from a map of its fields, nested dataclasses (fields whose default is one) included."""
    if not isinstance(d, dict):
        raise ConfigError(name, d, "a map")
    fields = set(cls.__dataclass_fields__)
    unknown = set(d) - fields
    if unknown:
        raise ConfigError(name, sorted(unknown), f"fields of {cls.__name__}: {sorted(fields)}")
    kw = dict(d)
    for k, sub in _nested(cls).items():
        if k in kw:
            kw[k] = _build(sub, kw[k], f"{name}.{k}")
    try:
        return cls(**kw)
    except TypeError as e:
        raise ConfigError(name, d, f"a valid {cls.__name__} ({e})") from None


def plan_config_from_dict(d: dict) -> PlanConfig:
    """Inverse of `plan_config_to_dict`; every dataclass validates itself on construction."""
    if not isinstance(d, dict):
        raise ConfigError("config", d, "a map")
    return PlanConfig(
        scenario=_build(CircleSwapConfig, d.get("scenario", {}), "scenario"),
        admm=_build(ADMMConfig, d.get("admm", {}), "admm"),
        delay=_build(DelayConfig, d.get("delay", {}), "delay"),
        iterations=d.get("iterations", 30),
        goal_tol=d.get("goal_tol", 0.1),
    )
