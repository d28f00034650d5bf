"""The command line's shared vocabulary: the closed sets of values (str enums, so `--help` lists
them and the shell completes them), the open ones (`open_set`: the names of a registry kind,
plug-ins included) and the names of the help panels the options are grouped in.

The closed sets are spelled out here, not imported from the domain, so that `swarm --help` does
not load the solvers; tests/swarm/cli/test_params.py holds them equal to the domain's. The open
ones are read from swarm/core/registry.py, which lists names without importing their code."""

from __future__ import annotations

import keyword
from enum import StrEnum

from swarm.core import registry

__all__ = [
    "METHOD_HELP",
    "PANEL_METHOD",
    "PANEL_NETWORK",
    "PANEL_OUTPUT",
    "PANEL_RECORDING",
    "PANEL_RUNTIME",
    "PANEL_SCENARIO",
    "PANEL_SECURITY",
    "SOLVER_HELP",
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
    "open_set",
    "plain",
]

PANEL_SCENARIO = "Scenario"
PANEL_METHOD = "Method"
PANEL_NETWORK = "Network"
PANEL_RECORDING = "Recording"
PANEL_SECURITY = "Security"
PANEL_OUTPUT = "Output"
PANEL_RUNTIME = "Runtime"

SOLVER_HELP = "Local-QP solver: osqp, piqp, hybrid (OSQP capped, PIQP for the solves that reach the cap) or an installed solver plug-in; default: the problem family's (docs/sweeps/solver.md)."
METHOD_HELP = "da (delay-aware), lb (lower-bound), fp (fixed penalty), rb (residual balancing), an installed policy plug-in, fc (fixed-constraint) or central (joint QP reference)."


def open_set(name: str, values: tuple[str, ...], doc: str) -> type[StrEnum]:
    """A StrEnum of a registry's names, made when the command line is built (one scan of the
    installed entry points, a few ms): `--help` lists them, the shell completes them."""
    member = lambda v: v if v.isidentifier() and not keyword.iskeyword(v) and v not in ("name", "value") else "v_" + v.encode().hex()  # noqa: E731
    e = StrEnum(name, {member(v): v for v in values})
    e.__doc__ = doc
    return e


Scenario = open_set("Scenario", (*registry.names("scenario"), "trajopt"), "`--scenario` of swarm up and plan: the MPC scenarios (plug-ins too), then trajopt.")
Method = open_set("Method", (*registry.names("policy"), "fc", "central"), "`swarm plan --method`: every penalty policy (plug-ins too), FC-Opt, the joint QP.")
DistributedMethod = open_set("DistributedMethod", (*registry.names("policy"), "fc"), "`swarm up --method`: the methods that run as one process per agent (no central).")
Solver = open_set("Solver", registry.names("solver"), "`--solver`: every local-QP backend (plug-ins too).")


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
