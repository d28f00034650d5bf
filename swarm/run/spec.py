"""One run's specification: its schedule, one-shot (trajectory optimisation) or receding horizon
(MPC), and the pacing of its deployed processes. Validated once, on construction; one
`to_dict` / `from_dict` carries it to every process of a deployed run and into recordings.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agent.admm import ADMMConfig
from agent.qp_solvers import OsqpSettings, SolverConfig
from agent.safety import SafetyConfig
from agent.schedule import Phases
from bridge.delay import DelayConfig
from sim.backend import BACKENDS
from sim.scenarios.trajopt import CircleSwapConfig
from swarm.core.config import from_dict, to_jsonable
from swarm.core.errors import ConfigError
from swarm.run.shared import SHARED
from swarm.core.limits import MAX_ADMM_ITERS, MAX_AGENTS, MAX_HORIZON, MAX_ITERATIONS, MAX_SIM_S, MAX_SQP_STEPS, MAX_WAIT_S, check_int, check_number

__all__ = ["FC_HARD", "OneShot", "Phases", "RecedingHorizon", "RunSpec", "Schedule", "SimOptions", "is_receding"]


FC_HARD = "fc-hard"  # FC-Opt with hard collision rows (RecedingHorizon.label), beside the soft-row "fc"


@dataclass(frozen=True)
class OneShot:
    """Trajectory optimisation: `iterations` ADMM iterations over the whole horizon, then the plans
    are what the robots execute. The defaults are the project's (swarm/run/shared.py), as the CLI's."""

    scenario: CircleSwapConfig = field(default_factory=lambda: SHARED.scenario)
    admm: ADMMConfig = field(default_factory=lambda: SHARED.admm)
    delay: DelayConfig = field(default_factory=DelayConfig)
    iterations: int = 30
    goal_tol: float = 0.1

    def __post_init__(self) -> None:
        check_int("iterations", self.iterations, 1, MAX_ITERATIONS)
        check_int("agents", self.scenario.n_agents, 2, MAX_AGENTS)
        check_int("K", self.scenario.K, 2, MAX_HORIZON)
        if self.delay.max_delay >= self.scenario.K:
            raise ConfigError("max_delay", self.delay.max_delay, f"< K={self.scenario.K} (the paper's d_max < K)")
        if self.admm.d_max != self.delay.d_max:
            raise ConfigError("admm.d_max", self.admm.d_max, f"equal to the delay model's bound {self.delay.d_max}")
        if self.admm.r_min != self.scenario.r_min:
            raise ConfigError("admm.r_min", self.admm.r_min, f"equal to the scenario's r_min {self.scenario.r_min}")

    @property
    def seed(self) -> int:
        return self.delay.seed

    @property
    def method(self) -> str:
        """The run's method, as `RecedingHorizon.method` (one name for both schedules)."""
        return self.admm.method


@dataclass(frozen=True)
class RecedingHorizon:
    """MPC: every control step, `admm_iters` ADMM iterations over a horizon that starts at the
    observed states; neighbourhoods re-chosen every step; a sim backend steps the world."""

    scenario: str = "circle"
    n_agents: int | None = None
    method: str = "da"
    delay: DelayConfig = field(default_factory=DelayConfig)
    admm_iters: int = 10
    sqp_steps: int = 1
    k_neighbours: int = 3
    global_update: str = "full"
    rho_x: float = 0.1
    rho_u: float = 0.001
    backend: str = "pybullet"
    time_limit: float | None = None
    margin: float | None = None  # collision margin over r_min; None: the scenario's
    # exact-L1 weight of the soft collision rows: a local MPC problem is never infeasible
    # because stale copies' plans collide; the sim's separation check stays the judge
    soft_collisions: float | None = 1000.0  # docs/sweeps/mpc_soft_weight.md
    # solver shared by every method in MPC: PIQP (docs/sweeps/solver.md: the Dubins local
    # solve's mean 0.24x and p95 0.06x OSQP's; drones 0.88x and 0.27x). With --solver osqp:
    # Ruiz scaling on (the drone QP is badly scaled: jerk and force inputs), an iteration cap
    # that bounds a control step (a capped solve counts as a failure: fallback), warm start
    # from the shifted plan at each step
    solver: SolverConfig = field(default_factory=lambda: SolverConfig("piqp", osqp=OsqpSettings(scaling=10, max_iter=4000)))
    warm_shift: bool = True
    # the safety filter between each robot's first command and the robot (agent/safety.py): on,
    # as `swarm up` and `swarm plan` run; the experiments' paper rows set it off (their `safety` axis)
    safety: SafetyConfig = field(default_factory=lambda: SafetyConfig(enabled=True))
    # the scenario's stage and terminal weights (q, r, qf) times this: an axis of the sensitivity
    # experiment (swarm/experiments/configs/mpc-sensitivity.toml), 1 everywhere else
    cost_scale: float = 1.0

    def __post_init__(self) -> None:
        check_number("cost_scale", self.cost_scale, 0.0, lo_open=True)
        if self.backend not in BACKENDS:
            raise ConfigError("backend", self.backend, f"one of {', '.join(BACKENDS)}")
        if self.n_agents is not None:
            check_int("n_agents", self.n_agents, 2, MAX_AGENTS)
        check_int("admm_iters", self.admm_iters, 1, MAX_ADMM_ITERS)
        check_int("sqp_steps", self.sqp_steps, 1, MAX_SQP_STEPS)
        check_int("k_neighbours", self.k_neighbours, 1, MAX_AGENTS)
        if self.time_limit is not None:
            check_number("time_limit", self.time_limit, 0.0, MAX_SIM_S, lo_open=True, unit="s")
        if self.margin is not None:
            check_number("margin", self.margin, 0.0)
        if self.method == "central":
            raise ConfigError("method", self.method, "a distributed method (da, lb, fp, rb, fc) for MPC")

    def admm(self, sc) -> ADMMConfig:
        """The agents' ADMM configuration in scenario `sc` (its r_min and margin)."""
        return ADMMConfig(
            method=self.method, rho_x=self.rho_x, rho_u=self.rho_u, d_max=self.delay.d_max, sqp_steps=self.sqp_steps,
            global_update=self.global_update, r_min=sc.r_min, margin=sc.margin, soft_collisions=self.soft_collisions,
            solver=self.solver, warm_shift=self.warm_shift,
        )

    @property
    def iters_per_step(self) -> int:
        return 1 if self.method == "fc" else self.admm_iters  # FC-Opt plans once per step

    @property
    def label(self) -> str:
        """The method as reports name it: FC-Opt with hard collision rows (Luis et al.'s: relaxed
        to the fallback only when the QP is infeasible) is `fc-hard`, beside the soft-row `fc`."""
        return FC_HARD if self.method == "fc" and self.soft_collisions is None else self.method


Schedule = OneShot | RecedingHorizon
_SCHEDULES = {"one_shot": OneShot, "receding_horizon": RecedingHorizon}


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
        check_number("cmd_timeout", self.cmd_timeout_s, 0.0, MAX_WAIT_S, lo_open=True, unit="s")
        check_number("lead_ms", self.lead_ms, 0.0, 10_000.0, unit="ms")


@dataclass(frozen=True)
class RunSpec:
    """One run: its schedule and, when deployed, how the sim paces it (receding horizon only)."""

    schedule: Schedule
    sim: SimOptions = field(default_factory=SimOptions)

    def __post_init__(self) -> None:
        if not isinstance(self.schedule, (OneShot, RecedingHorizon)):
            raise ConfigError("schedule", type(self.schedule).__name__, "OneShot or RecedingHorizon")

    @property
    def receding(self) -> bool:
        return isinstance(self.schedule, RecedingHorizon)

    def to_dict(self) -> dict:
        name = "receding_horizon" if self.receding else "one_shot"
        return to_jsonable({name: self.schedule, "sim": self.sim} if self.receding else {name: self.schedule})

    @classmethod
    def from_dict(cls, d: dict, expect: type | None = None) -> RunSpec:
        """Inverse of `to_dict`; every dataclass validates itself on construction. `expect`
        (OneShot or RecedingHorizon): a spec of the other schedule is refused."""
        if not isinstance(d, dict):
            raise ConfigError("config", d, "a map")
        names = [k for k in d if k in _SCHEDULES]
        if len(names) != 1 or set(d) - {names[0], "sim"}:
            raise ConfigError("config", sorted(map(str, d)), f"one of {', '.join(_SCHEDULES)}, and sim with a receding horizon")
        name = names[0]
        if expect is not None and _SCHEDULES[name] is not expect:
            raise ConfigError("config", name, f"a {expect.__name__} schedule")
        return cls(from_dict(_SCHEDULES[name], d[name], name), from_dict(SimOptions, d.get("sim", {}), "sim"))


def is_receding(d) -> bool:
    """A RunSpec dict of a receding-horizon run."""
    return isinstance(d, dict) and "receding_horizon" in d
