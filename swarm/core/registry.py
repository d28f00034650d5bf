"""The front door: every penalty policy, scenario, robot model and local-QP solver is found here by name.

Four kinds, each with an entry-point group through which an installed package adds its own, as
Gymnasium registers environments and pytest finds plug-ins:

| kind | group | the factory (its value `pkg.module:attr`) | returns |
|---|---|---|---|
| policy | `swarm.policies` | `factory(rho_base, mu_base, d_max)` | a `PenaltyPolicy` (agent/policies.py) |
| scenario | `swarm.scenarios` | `factory(n, seed)` | an `MPCScenario` (sim/scenarios/mpc.py) |
| model | `swarm.models` | `factory(dt)` | a `DynamicsModel` (agent/models.py) |
| solver | `swarm.solvers` | `factory(structure, config)` | a `QPBackend` (agent/qp_solvers.py) |

The entry point's name is the name users type (`--method mine`); it travels in the RunSpec and
every process of the run loads the code behind it when it builds (a joiner without the package is
refused in one line). Names, and the metadata given to `register`, are read without importing the
code: `--help` and completion stay fast. The built-ins are registered here by `module:attr` for the
same reason (the base layer names them, it does not import them). A plug-in that cannot be imported,
a factory that raises, an object without a member of its protocol, two plug-ins of one name and a
name that shadows a built-in are each a `PluginError`: one line naming the plug-in, its
distribution and what is wrong.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from swarm.core.errors import ConfigError

__all__ = ["BUILTIN", "GROUPS", "KINDS", "PROTOCOLS", "Entry", "PluginError", "Registry", "REGISTRY", "check", "entry", "make", "names", "problems", "raise_problem", "register"]

KINDS = ("policy", "scenario", "model", "solver")
GROUPS = {"policy": "swarm.policies", "scenario": "swarm.scenarios", "model": "swarm.models", "solver": "swarm.solvers"}
BUILTIN = "swarm"  # the distribution of the built-ins

# the members each kind's object must have (the protocols' own, docs/extending.md)
PROTOCOLS: dict[str, tuple[str, ...]] = {
    "policy": ("name", "rho_base", "mu_base", "local", "global_weights", "equal_weights_in_avg", "observe"),
    "scenario": ("name", "model", "x0", "goals", "r_min", "margin", "time_limit", "goal_tol", "q", "r", "qf", "K", "task_logic"),
    "model": ("name", "nx", "nu", "dt", "pos_idx", "linear", "u_min", "u_max", "x_min", "x_max", "linearize", "step", "fallback",
              "reanchor", "kinematics", "brake_decel", "heading_idx", "shape"),
    "solver": ("name", "solve", "warm_start"),
}


class PluginError(ConfigError):
    """A plug-in that cannot serve: the message names it, its distribution and what is wrong."""

    def __init__(self, kind: str, name: str, dist: str, what: str) -> None:
        self.kind, self.plugin, self.dist = kind, name, dist
        ConfigError.__init__(self, "plug-in", name, what)
        self.args = (f"{kind} plug-in {name!r} (from {dist}): {what}",)

    def __str__(self) -> str:
        return self.args[0]


@dataclass(frozen=True)
class Entry:
    """One registered name: where its factory lives, who provides it, what is known of it unloaded."""

    kind: str
    name: str
    target: str | Callable  # "pkg.module:attr", or the factory itself
    dist: str = BUILTIN
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def builtin(self) -> bool:
        return self.dist == BUILTIN

    def load(self) -> Callable:
        """The factory, imported now."""
        if callable(self.target):
            return self.target
        mod, _, attr = self.target.partition(":")
        try:
            obj = importlib.import_module(mod)
            for part in attr.split(".") if attr else ():
                obj = getattr(obj, part)
        except Exception as e:  # noqa: BLE001 - whatever the plug-in's import raises is its fault, named
            raise PluginError(self.kind, self.name, self.dist, f"{self.target} cannot be imported: {type(e).__name__}: {e}") from None
        if not callable(obj):
            raise PluginError(self.kind, self.name, self.dist, f"{self.target} is not callable")
        return obj


class Registry:
    """The built-ins, plus the entry points of every installed distribution (read once, lazily)."""

    def __init__(self, builtins: Iterable[Entry] = ()) -> None:
        self._own: dict[str, dict[str, Entry]] = {k: {} for k in KINDS}
        for e in builtins:
            self._own[e.kind][e.name] = e
        self._found: dict[str, dict[str, Entry]] | None = None
        self._problems: list[PluginError] = []
        self._lock = threading.Lock()

    def register(self, kind: str, name: str, factory: str | Callable, **meta: Any) -> Entry:
        """Add `name` of `kind` (a plug-in calls this only for names it adds in-process: tests,
        notebooks; an installed package uses its entry-point group)."""
        if kind not in KINDS:
            raise ConfigError("kind", kind, f"one of {', '.join(KINDS)}")
        if name in self._own[kind]:
            raise PluginError(kind, name, _dist_of(factory), f"the name is taken by {self._own[kind][name].dist}")
        e = Entry(kind, name, factory, _dist_of(factory), dict(meta))
        self._own[kind][name] = e
        return e

    def unregister(self, kind: str, name: str) -> None:
        if name in self._own[kind] and not self._own[kind][name].builtin:
            del self._own[kind][name]

    def _discover(self) -> dict[str, dict[str, Entry]]:
        with self._lock:
            if self._found is None:
                found: dict[str, dict[str, Entry]] = {k: {} for k in KINDS}
                problems = []
                installed = metadata.entry_points()  # one scan of every distribution (~3 ms), then by group
                for kind, group in GROUPS.items():
                    for ep in installed.select(group=group):
                        dist = ep.dist.name if ep.dist is not None else "an unknown distribution"
                        e = Entry(kind, ep.name, ep.value, dist)
                        if ep.name in self._own[kind] and self._own[kind][ep.name].builtin:
                            problems.append(PluginError(kind, ep.name, dist, "its name shadows a built-in of swarm: choose another"))
                        elif ep.name in found[kind] and found[kind][ep.name].target != e.target:
                            other = found[kind].pop(ep.name)
                            problems.append(PluginError(kind, ep.name, dist, f"{other.dist} registers the same name: uninstall one of them"))
                        elif not any(p.kind == kind and p.plugin == ep.name for p in problems):
                            found[kind][ep.name] = e
                self._found, self._problems = found, problems
            return self._found

    def forget(self) -> None:
        """Read the entry points again at the next lookup (a package installed meanwhile)."""
        with self._lock:
            self._found = None

    def entries(self, kind: str) -> dict[str, Entry]:
        found = self._discover()
        return {**self._own[kind], **{n: e for n, e in found[kind].items() if n not in self._own[kind]}}

    def names(self, kind: str) -> tuple[str, ...]:
        """Every usable name of `kind`: the built-ins in their order, then the plug-ins sorted."""
        es = self.entries(kind)
        own = [n for n, e in es.items() if e.builtin]
        return tuple(own + sorted(n for n, e in es.items() if not e.builtin))

    def problems(self) -> list[PluginError]:
        self._discover()
        return list(self._problems)

    def raise_problem(self, kind: str, name: str) -> None:
        """Raises the problem of plug-in `name` of `kind`, if it has one (a name found nowhere
        else: the caller says what is allowed)."""
        bad = [p for p in self.problems() if p.kind == kind and p.plugin == name]
        if bad:
            raise bad[0]

    def check(self) -> None:
        """Raises the first plug-in problem (a command that starts a run calls this at its edge)."""
        probs = self.problems()
        if probs:
            raise probs[0]

    def entry(self, kind: str, name: str, what: str | None = None) -> Entry:
        es = self.entries(kind)
        if name not in es:
            self.raise_problem(kind, name)
            raise ConfigError(what or kind, name, f"one of {', '.join(self.names(kind))} (installed {GROUPS[kind]} plug-ins included)")
        return es[name]

    def make(self, kind: str, name: str, *args: Any, what: str | None = None) -> Any:
        """The object `name`'s factory makes from `args`, checked against its kind's protocol."""
        e = self.entry(kind, name, what)
        factory = e.load()
        try:
            obj = factory(*args)
        except ConfigError as err:
            if e.builtin:
                raise
            raise PluginError(kind, name, e.dist, f"its factory refused its arguments: {err}") from None
        except Exception as err:  # noqa: BLE001 - the plug-in's own failure, named
            if e.builtin:
                raise
            raise PluginError(kind, name, e.dist, f"its factory raised {type(err).__name__}: {err}") from None
        missing = [m for m in PROTOCOLS[kind] if not hasattr(obj, m)]
        if missing:
            raise PluginError(kind, name, e.dist, f"{type(obj).__name__} lacks {', '.join(missing)} of the {kind} protocol (docs/extending.md)")
        return obj


def _dist_of(factory: str | Callable) -> str:
    mod = factory.partition(":")[0] if isinstance(factory, str) else getattr(factory, "__module__", "")
    top = (mod or "").split(".")[0]
    return BUILTIN if top in ("agent", "sim", "swarm", "bridge") else f"module {mod}"


def _builtins() -> list[Entry]:
    def b(kind: str, name: str, target: str, **meta: Any) -> Entry:
        return Entry(kind, name, target, BUILTIN, meta)

    return [
        b("policy", "da", "agent.policies:delay_aware", label="DA-ADMM", summary="Delay-aware: rho_base / (1 + d) in every update (the paper's method)"),
        b("policy", "lb", "agent.policies:lower_bound", label="LB-ADMM", summary="rho_base / (1 + d_max), fixed; plain average", same_as_at_zero_delay="da"),
        b("policy", "fp", "agent.policies:fixed_penalty", label="FP-ADMM", summary="rho_base, fixed; plain average", same_as_at_zero_delay="da"),
        b("policy", "rb", "agent.policies:residual_balancing", label="RB-ADMM", summary="residual balancing of each agent's own rho"),
        b("scenario", "circle", "sim.scenarios.mpc:circle", agents=8, summary="Dubins cars swap across a circle"),
        b("scenario", "warehouse", "sim.scenarios.mpc:warehouse", agents=8, summary="Dubins cars shuttle boxes between two conveyor belts"),
        b("scenario", "drones", "sim.scenarios.mpc:drones", agents=10, summary="3D drones (linear 9-state model) swap through a tilted ring"),
        b("model", "double_integrator_2d", "agent.models:DoubleIntegrator2D", summary="planar point mass, acceleration input"),
        b("model", "dubins", "agent.models:DubinsCar", summary="planar car: heading, speed; acceleration and turn rate"),
        b("model", "drone_3d", "agent.models:Drone3D", summary="3D point mass with jerk and force inputs"),
        b("solver", "osqp", "agent.qp_solvers:OsqpBackend.of", summary="OSQP, updated in place, warm started"),
        b("solver", "piqp", "agent.qp_solvers:PiqpBackend.of", summary="PIQP interior point (sparse or multistage KKT)"),
        b("solver", "hybrid", "agent.qp_solvers:HybridBackend.of", summary="OSQP capped, PIQP for the solves that reach the cap"),
    ]


REGISTRY = Registry(_builtins())


def register(kind: str, name: str, factory: str | Callable, **meta: Any) -> Entry:
    return REGISTRY.register(kind, name, factory, **meta)


def names(kind: str) -> tuple[str, ...]:
    return REGISTRY.names(kind)


def entry(kind: str, name: str, what: str | None = None) -> Entry:
    return REGISTRY.entry(kind, name, what)


def make(kind: str, name: str, *args: Any, what: str | None = None) -> Any:
    return REGISTRY.make(kind, name, *args, what=what)


def problems() -> list[PluginError]:
    return REGISTRY.problems()


def check() -> None:
    REGISTRY.check()


def raise_problem(kind: str, name: str) -> None:
    REGISTRY.raise_problem(kind, name)
