"""The command line's sets are the domain's, in the domain's order (the error messages list them so);
the open ones (methods, scenarios, solvers) are the registry's, plug-ins included."""

from __future__ import annotations

from agent.base import GLOBAL_UPDATES
from agent.policies import methods
from agent.qp_solvers import solvers
from agent.safety import SAFETY_MODES
from sim.backend import BACKENDS
from sim.scenarios.mpc import scenarios
from swarm.cli.params import (
    AgentLossPolicy,
    Backend,
    DistributedMethod,
    Executor,
    GlobalUpdate,
    Method,
    RecordMode,
    Safety,
    SafetyAxis,
    Scenario,
    Solver,
    Transport,
    plain,
)
from swarm.deploy.roster import AGENT_LOSS
from swarm.experiments.runner import EXECUTORS
from swarm.experiments.zenoh_trials import TRANSPORTS
from swarm.recorder.modes import RECORD_MODES


def _values(enum) -> tuple[str, ...]:
    return tuple(m.value for m in enum)


def test_sets_equal_the_domain():
    assert _values(Method) == methods()
    assert _values(DistributedMethod) == tuple(m for m in methods() if m != "central")
    assert _values(Solver) == solvers()
    assert _values(Backend) == BACKENDS
    assert _values(GlobalUpdate) == GLOBAL_UPDATES
    assert _values(Transport) == TRANSPORTS
    assert _values(AgentLossPolicy) == AGENT_LOSS
    assert _values(Safety) == SAFETY_MODES and _values(SafetyAxis) == (*SAFETY_MODES, "both")
    assert _values(Executor) == EXECUTORS
    assert _values(RecordMode) == RECORD_MODES


def test_scenarios_are_the_mpc_ones_then_trajopt():
    assert _values(Scenario) == (*scenarios(), "trajopt")


def test_plain_gives_the_bare_value():
    assert plain(AgentLossPolicy.continue_) == "continue" and type(plain(Method.da)) is str
    assert plain(None) is None and plain("da") == "da"
