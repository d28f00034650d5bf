"""The guards behind the decoder: non-finite data never reaches the solver (refused, counted), and an
agent drops iteration counters outside its window as future / stale before they touch its state."""

from __future__ import annotations

import time

import numpy as np

from agent.local_qp import NON_FINITE
from agent.messages import ConsensusMsg, CopyMsg
from agent.node import MAX_AGE, AgentNode
from sim.scenarios.trajopt import CircleSwapConfig, circle_swap
from swarm.core.clock import RunClock
from swarm.core.lifecycle import ShutdownFlag
from swarm.run.build import build_one
from swarm.run.spec import OneShot


def _agent():
    cfg = OneShot(scenario=CircleSwapConfig(n_agents=3, K=8))
    problem = circle_swap(cfg.scenario, seed=0)
    return build_one(problem, cfg.admm, 0), problem


def test_nan_consensus_never_reaches_the_solver(monkeypatch):
    a, _ = _agent()
    a.local_update(0)
    a.global_update(0)
    a.dual_update(0)
    a.end_iteration()
    X_before, f0 = a.X.copy(), a.failures
    calls = []
    orig = a.qp.backend.solve
    monkeypatch.setattr(a.qp.backend, "solve", lambda data, limit: calls.append(data) or orig(data, limit))
    # bypass the decoder: a NaN z from a neighbour, as if a numerical blow-up produced it
    z = np.full_like(a.Z[1], np.nan)
    a.receive(ConsensusMsg(a.nbrs[1], 0, 1, z, a.W[1].copy()))
    a.dual_update(1)
    msgs = a.local_update(2)
    assert calls == [], "the solver got data after a NaN came in"
    assert a.qp.refused == 1 and a.last_ok is False and a.failures == f0 + 1
    assert np.array_equal(a.X, X_before) and all(np.all(np.isfinite(m.x)) for m in msgs)
    assert a.qp.solve().status == NON_FINITE


def test_agent_drops_counters_outside_its_window():
    a, problem = _agent()
    node = AgentNode(None, "r", 0, ShutdownFlag(install=False))
    node.agent = a
    period = 100_000_000
    node.run_clock = RunClock(time.time_ns() - 100 * period - period // 2, period)  # counter 100
    nb = a.nbrs[1]
    K = problem.K

    def copy(it):
        z = np.zeros((K + 1, 4))
        return ("msg", time.time_ns(), time.time_ns(), CopyMsg(nb, 0, it, z, np.zeros((K, 2)), z, np.zeros((K, 2)), 0.1, 0.001))

    for it in (10**6, 103, 100 - MAX_AGE - 1, 0, 101, 100 - MAX_AGE):
        node._handle(copy(it), None)
    assert node.rejected.as_dict() == {"future": 2, "stale": 2}
    assert node.received == 2
    h = a.hindex[nb]
    assert a.c_stamp[h] == 101  # the in-window message, not the one from the future, set the stamp
