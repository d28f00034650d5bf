"""Declarative experiment configurations (TOML): what to run, read and validated in one place."""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path

from agent.policies import admm_methods
from agent.qp_solvers import solvers, with_backend
from agent.safety import SAFETY_MODES, SafetyConfig
from bridge.delay import DelayConfig
from sim.scenarios.mpc import make_scenario, scenarios
from swarm.core.errors import ConfigError
from swarm.core.limits import MAX_AGENTS, MAX_ITERATIONS, MAX_TRIALS, SEED_MAX, SEED_WHY, check_int, is_int, is_number
from swarm.core.wire import MAX_AGE
from swarm.experiments.trials import Trial
from swarm.run.shared import SHARED
from swarm.run.spec import FC_HARD, OneShot, RecedingHorizon

__all__ = ["ExperimentSpec", "build_trials", "builtin_names", "in_file", "load_spec"]

KINDS = ("trajopt", "mpc")


def methods_of(kind: str) -> tuple[str, ...]:
    """The methods an experiment of `kind` may compare: every registered penalty policy (plug-ins
    too), FC-Opt, for trajectory optimisation the centralised reference, for MPC FC-Opt with hard
    collision rows (`fc-hard`, Luis et al.'s formulation; `fc` keeps the shared soft rows)."""
    return (*admm_methods(), "fc", *(("central",) if kind == "trajopt" else (FC_HARD,)))
_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")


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
    # MPC sensitivity axes, shared by every method (empty: the shared value): rho_base scales the
    # penalty pair (rho_x, rho_u) together, cost_scale the scenario's weights (q, r, qf)
    rho_base: tuple[float, ...] = ()
    cost_scale: tuple[float, ...] = ()
    design: str = "grid"  # grid: every (rho_base, cost_scale) pair; cross: each axis with the other at its shared value

    def __post_init__(self) -> None:
        # every field's type too: a TOML file gives str, int, float, bool and lists of any of them,
        # and `trials = "two"` must be refused here, not fail in a comparison deep in the runner
        _name("name", self.name)
        _one_of("kind", self.kind, KINDS)
        allowed = methods_of(self.kind)
        _list("methods", self.methods, lambda m: m in allowed, f"methods from {', '.join(allowed)}")
        if not isinstance(self.scenario, str):
            raise ConfigError("scenario", self.scenario, "a string")
        if self.kind == "mpc" and self.scenario not in scenarios():
            raise ConfigError("scenario", self.scenario, f"one of {', '.join(scenarios())} for kind = 'mpc'")
        _list("delay_prob", self.delay_prob, lambda p: is_number(p) and 0.0 <= p <= 1.0, "numbers in [0, 1]")
        K = SHARED.scenario.K if self.kind == "trajopt" else make_scenario(self.scenario, None, 0).K
        _list("max_delay", self.max_delay, lambda d: is_int(d) and 1 <= d < K, f"integers in 1..{K - 1}, below K={K} (the planning horizon in knots)")
        _list("global_update", self.global_update, lambda g: g in ("full", "avg"), "'full' and/or 'avg'")
        check_int("trials", self.trials, 1, MAX_TRIALS)
        last = SEED_MAX - (self.trials - 1)  # the seeds are seed0 .. seed0 + trials - 1
        check_int("seed0", self.seed0, 0, last, f"(with trials = {self.trials}: the last seed travels on the wire as a 64-bit integer)" if last < SEED_MAX else SEED_WHY)
        check_int("agents", self.agents, 2, MAX_AGENTS)
        check_int("iterations", self.iterations, 1, MAX_ITERATIONS)
        _list("solver", self.solver, lambda b: b in solvers(), f"solvers from {', '.join(solvers())}", empty=True)
        _list("safety", self.safety, lambda f: f in SAFETY_MODES, f"{' and/or '.join(SAFETY_MODES)}")
        for key in ("rho_base", "cost_scale"):
            _list(key, getattr(self, key), lambda v: is_number(v) and 0.0 < v <= 1e6, "numbers in (0, 1e6]", empty=True)
            if self.kind != "mpc" and getattr(self, key):
                raise ConfigError(key, list(getattr(self, key)), "[] for kind = 'trajopt' (an MPC sensitivity axis)")
        _one_of("design", self.design, ("grid", "cross"))
        if self.kind != "mpc" and self.safety != ("off",):
            raise ConfigError("safety", list(self.safety), "[\"off\"] for kind = 'trajopt' (the filter acts on MPC commands)")

    @property
    def seeds(self) -> range:
        return range(self.seed0, self.seed0 + self.trials)

    @property
    def cells(self) -> list[tuple[float, float]]:
        """The (rho_base, cost_scale) points of an MPC experiment, in the file's order; one point,
        the shared values, when neither axis is given."""
        ref = RecedingHorizon()
        r0, c0 = ref.rho_x, ref.cost_scale
        R, C = self.rho_base or (r0,), self.cost_scale or (c0,)
        if self.design == "grid":
            return [(r, c) for c in C for r in R]
        out = [(r, c0) for r in R] + [(r0, c) for c in C]
        return list(dict.fromkeys(out))

    @property
    def sensitivity(self) -> bool:
        return len(self.cells) > 1


def _name(key: str, v: object) -> None:
    # the report's title and the default output folder recordings/<name>: no path in it
    if not (isinstance(v, str) and _NAME.fullmatch(v)):
        raise ConfigError(key, v, "1-64 characters from A-Z, a-z, 0-9, _, - and . (not first): it names the output folder")


def _one_of(key: str, v: object, allowed: tuple[str, ...]) -> None:
    if not (isinstance(v, str) and v in allowed):
        raise ConfigError(key, v, f"one of {', '.join(allowed)}")


def _list(key: str, v: object, ok, what: str, empty: bool = False) -> None:
    """A list (a tuple once loaded) of distinct values each `ok`: a repeated value would be a
    repeated trial with the same key."""
    if not isinstance(v, tuple) or (not v and not empty):
        raise ConfigError(key, list(v) if isinstance(v, tuple) else v, f"a list of {what}" + ("" if empty else ", at least one"))
    for x in v:
        if not ok(x):
            raise ConfigError(key, list(v), f"a list of {what} ({x!r} is not)")
    if len(set(v)) != len(v):
        raise ConfigError(key, list(v), f"a list of {what}, each once")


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
    if isinstance(kw["delay_prob"], tuple):  # `[0, 0.2]`: 0 is the 0.0 of the trial keys, not a new condition
        kw["delay_prob"] = tuple(float(p) if is_int(p) else p for p in kw["delay_prob"])
    try:
        return ExperimentSpec(**kw)
    except ConfigError as e:
        raise in_file(where, e) from None


def in_file(where: str, e: ConfigError) -> ConfigError:
    """The error of a field of an experiment file, naming the file and the key."""
    value = list(e.value) if isinstance(e.value, tuple) else e.value  # as the file has it (a TOML list)
    return ConfigError(f"{where}: {e.name}", value, e.allowed)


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
        if name is not None:
            _name("NAME", name)
            spec = replace(spec, name=name)
        return spec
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
    if zenoh is not None and max(spec.max_delay) > MAX_AGE:
        raise ConfigError("max_delay", list(spec.max_delay), f"integers <= {MAX_AGE} with --transport zenoh (a receiver drops older messages as stale)")
    if spec.kind == "mpc":
        solvers = [with_backend(RecedingHorizon().solver, b) for b in spec.solver] or [RecedingHorizon().solver]
        ref = RecedingHorizon()
        for s in spec.seeds:
            for d in spec.max_delay:
                for p in spec.delay_prob:
                    for rho, cost in spec.cells:
                        for m in spec.methods:
                            hard = m == FC_HARD  # FC-Opt, its collision rows hard (None: no soft weight)
                            for q in solvers:
                                for f in spec.safety:
                                    out.append(Trial(RecedingHorizon(
                                        scenario=spec.scenario, method="fc" if hard else m, delay=DelayConfig(p, d, 0.0, s), backend="kinematic", solver=q,
                                        safety=SafetyConfig.of(f), rho_x=rho, rho_u=rho * ref.rho_u / ref.rho_x, cost_scale=cost,
                                        soft_collisions=None if hard else ref.soft_collisions), zenoh=zenoh))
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
