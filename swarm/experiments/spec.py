"""Declarative experiment configurations (TOML): what to run, read and validated in one place."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path

from agent.qp_solvers import SOLVERS, with_backend
from agent.safety import SAFETY_MODES, SafetyConfig
from bridge.delay import DelayConfig
from swarm.core.errors import ConfigError
from swarm.experiments.trials import Trial
from swarm.run.shared import SHARED
from swarm.run.spec import OneShot, RecedingHorizon

__all__ = ["ExperimentSpec", "build_trials", "builtin_names", "load_spec"]

KINDS = ("trajopt", "mpc")
MPC_SCENARIOS = ("circle", "warehouse", "drones")
TRAJOPT_METHODS = ("da", "lb", "fp", "rb", "fc", "central")
MPC_METHODS = ("da", "lb", "fp", "rb", "fc")


@dataclass(frozen=True)
class ExperimentSpec:
    name: str
    kind: str
    methods: tuple[str, ...]
    delay_prob: tuple[float, ...]
    max_delay: tuple[int, ...] = (2,)
    trials: int = 10
    seed0: int = 0
    scenario: str = "circle"
    global_update: tuple[str, ...] = ("full",)
    agents: int = 8
    iterations: int = 30
    solver: tuple[str, ...] = ()  # local-QP backends as an axis; empty: the problem family's default
    safety: tuple[str, ...] = ("off",)  # MPC: the safety filter as an axis (agent/safety.py), "off" and/or "on"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError("kind", self.kind, f"one of {', '.join(KINDS)}")
        allowed = TRAJOPT_METHODS if self.kind == "trajopt" else MPC_METHODS
        for m in self.methods:
            if m not in allowed:
                raise ConfigError("methods", m, f"one of {', '.join(allowed)}")
        if not self.methods:
            raise ConfigError("methods", list(self.methods), "at least one method")
        if self.kind == "mpc" and self.scenario not in MPC_SCENARIOS:
            raise ConfigError("scenario", self.scenario, f"one of {', '.join(MPC_SCENARIOS)} for kind = 'mpc'")
        for p in self.delay_prob:
            if not 0.0 <= p <= 1.0:
                raise ConfigError("delay_prob", p, "[0, 1]")
        for d in self.max_delay:
            if not (isinstance(d, int) and d >= 1):
                raise ConfigError("max_delay", d, "an integer >= 1")
        for g in self.global_update:
            if g not in ("full", "avg"):
                raise ConfigError("global_update", g, "'full' or 'avg'")
        if self.trials < 1:
            raise ConfigError("trials", self.trials, ">= 1")
        if self.seed0 < 0:
            raise ConfigError("seed0", self.seed0, ">= 0")
        if self.agents < 2:
            raise ConfigError("agents", self.agents, ">= 2")
        if self.iterations < 1:
            raise ConfigError("iterations", self.iterations, ">= 1")
        for s in self.solver:
            if s not in SOLVERS:
                raise ConfigError("solver", s, f"one of {', '.join(SOLVERS)}")
        if not self.safety or any(s not in SAFETY_MODES for s in self.safety):
            raise ConfigError("safety", list(self.safety), f"a list of {' and/or '.join(SAFETY_MODES)}")
        if self.kind != "mpc" and self.safety != ("off",):
            raise ConfigError("safety", list(self.safety), "[\"off\"] for kind = 'trajopt' (the filter acts on MPC commands)")

    @property
    def seeds(self) -> range:
        return range(self.seed0, self.seed0 + self.trials)


def builtin_names() -> list[str]:
    d = resources.files("swarm.experiments") / "configs"
    return sorted(p.name[: -len(".toml")] for p in d.iterdir() if p.name.endswith(".toml"))


def _from_dict(d: dict, where: str) -> ExperimentSpec:
    known = {f.name for f in fields(ExperimentSpec)}
    for k in d:
        if k not in known:
            raise ConfigError(f"{where}: key", k, f"one of {', '.join(sorted(known))}")
    for req in ("name", "kind", "methods", "delay_prob"):
        if req not in d:
            raise ConfigError(f"{where}: key", req, "present (it is required)")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    for k in ("solver", "safety"):
        if isinstance(kw.get(k), str):
            kw[k] = (kw[k],)
    return ExperimentSpec(**kw)


def load_spec(name: str | None = None, config: Path | None = None) -> ExperimentSpec:
    """A built-in experiment by name, or a TOML file (`config`)."""
    if config is not None:
        path = Path(config)
        if not path.is_file():
            raise ConfigError("--config", str(path), "an existing TOML file")
        try:
            d = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as e:
            raise ConfigError("--config", str(path), f"valid TOML ({e})") from None
        spec = _from_dict(d, str(path))
        return spec if name is None else replace(spec, name=name)
    names = builtin_names()
    if name not in names:
        raise ConfigError("experiment", name, f"one of {', '.join(names)}, or --config FILE")
    text = (resources.files("swarm.experiments") / "configs" / f"{name}.toml").read_text()
    return _from_dict(tomllib.loads(text), f"{name}.toml")


def build_trials(spec: ExperimentSpec, zenoh=None) -> list:
    """Every trial of the experiment, seed-major (an interrupted run has balanced conditions).
    `zenoh` (a ZenohOptions) runs each through a `swarm up` tree instead of in-process."""
    out: list = []
    if zenoh is not None and "central" in spec.methods:
        raise ConfigError("methods", "central", "distributed methods only with --transport zenoh (the centralised reference has no network)")
    if spec.kind == "mpc":
        solvers = [with_backend(RecedingHorizon().solver, b) for b in spec.solver] or [RecedingHorizon().solver]
        for s in spec.seeds:
            for d in spec.max_delay:
                for p in spec.delay_prob:
                    for m in spec.methods:
                        for q in solvers:
                            for f in spec.safety:
                                out.append(Trial(RecedingHorizon(scenario=spec.scenario, method=m, delay=DelayConfig(p, d, 0.0, s), backend="kinematic", solver=q, safety=SafetyConfig.of(f)), zenoh=zenoh))
        return out
    sc = replace(SHARED.scenario, n_agents=spec.agents)
    solvers = [with_backend(SHARED.admm.solver, b) for b in spec.solver] or [SHARED.admm.solver]
    for s in spec.seeds:
        for d in spec.max_delay:
            for p in spec.delay_prob:
                delay = DelayConfig(p, d, 0.0, s)
                for m in spec.methods:
                    rules = spec.global_update if m not in ("fc", "central") else spec.global_update[:1]
                    for g in rules:
                        for q in solvers:
                            admm = replace(SHARED.admm, method=m, global_update=g, solver=q, d_max=delay.d_max, r_min=sc.r_min)
                            out.append(Trial(OneShot(scenario=sc, admm=admm, delay=delay, iterations=spec.iterations), zenoh=zenoh))
    return out
