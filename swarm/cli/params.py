"""The command line's shared vocabulary: the closed sets of values (str enums, so `--help` lists
them and the shell completes them) and the names of the help panels the options are grouped in.

The sets are spelled out here, not imported from the domain, so that `swarm --help` does not load
the solvers; tests/swarm/cli/test_params.py holds them equal to the domain's."""

from __future__ import annotations

from enum import StrEnum

__all__ = [
    "PANEL_METHOD",
    "PANEL_NETWORK",
    "PANEL_OUTPUT",
    "PANEL_RECORDING",
    "PANEL_RUNTIME",
    "PANEL_SCENARIO",
    "PANEL_SECURITY",
    "AgentLossPolicy",
    "Backend",
    "DistributedMethod",
    "Executor",
    "GlobalUpdate",
    "Method",
    "RecordMode",
    "Safety",
    "SafetyAxis",
    "Scenario",
    "Solver",
    "Transport",
    "plain",
]

PANEL_SCENARIO = "Scenario"
PANEL_METHOD = "Method"
PANEL_NETWORK = "Network"
PANEL_RECORDING = "Recording"
PANEL_SECURITY = "Security"
PANEL_OUTPUT = "Output"
PANEL_RUNTIME = "Runtime"


class Scenario(StrEnum):
    """`swarm up --scenario` (sim.scenarios.mpc.SCENARIOS, then trajopt)."""

    circle = "circle"
    warehouse = "warehouse"
    drones = "drones"
    trajopt = "trajopt"


class Method(StrEnum):
    """`swarm plan --method` (agent.policies.METHODS)."""

    da = "da"
    lb = "lb"
    fp = "fp"
    rb = "rb"
    fc = "fc"
    central = "central"


class DistributedMethod(StrEnum):
    """`swarm up --method`: the methods that run as one process per agent (no central)."""

    da = "da"
    lb = "lb"
    fp = "fp"
    rb = "rb"
    fc = "fc"


class Executor(StrEnum):
    """`swarm experiment --executor` (swarm.experiments.runner / dask_executor)."""

    local = "local"
    dask = "dask"


class Safety(StrEnum):
    """`swarm up --safety` (agent.safety.SAFETY_MODES)."""

    off = "off"
    on = "on"


class SafetyAxis(StrEnum):
    """`swarm experiment --safety`: one mode for every trial, or both as an axis."""

    off = "off"
    on = "on"
    both = "both"


class Solver(StrEnum):
    """`--solver` (agent.qp_solvers.SOLVERS)."""

    osqp = "osqp"
    piqp = "piqp"
    hybrid = "hybrid"


class Backend(StrEnum):
    """`swarm up --backend` (sim.backend.BACKENDS)."""

    pybullet = "pybullet"
    kinematic = "kinematic"


class GlobalUpdate(StrEnum):
    """`swarm plan --global-update` (agent.base.GLOBAL_UPDATES)."""

    full = "full"
    avg = "avg"


class Transport(StrEnum):
    """`swarm experiment --transport` (swarm.experiments.zenoh_trials.TRANSPORTS)."""

    inproc = "inproc"
    zenoh = "zenoh"


class AgentLossPolicy(StrEnum):
    """`swarm up --on-agent-loss` (swarm.deploy.roster.AGENT_LOSS)."""

    abort = "abort"
    continue_ = "continue"


def plain(value: StrEnum | str | None) -> str | None:
    """The value as a plain str (what the configs and the wire carry), None kept."""
    return None if value is None else str(value.value if isinstance(value, StrEnum) else value)


class RecordMode(StrEnum):
    """`swarm up --record` (swarm.recorder.modes.RECORD_MODES)."""

    all = "all"
    viz = "viz"
    none = "none"
