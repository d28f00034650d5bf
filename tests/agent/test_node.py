"""The agent node's loop without Zenoh: nodes on the in-memory loopback bus, with a zero-delay
forwarder standing in for the proxy.

In virtual time (one thread, no waiting) the phase schedule reproduces the in-process engine
exactly. On the wall clock, an agent that overruns its period is really late: it skips
iterations and its peers measure the staleness of its messages.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from agent.node import AgentNode
from agent.schedule import Phases
from bridge.delay import DelayConfig, DelayModel
from sim.scenarios.trajopt import CircleSwapConfig
from swarm.core.clock import RunClock, VirtualClock
from swarm.core.keys import in_key, parse_key
from swarm.core.lifecycle import ShutdownFlag
from swarm.core.transport import LoopbackHub
from swarm.core.wire import decode
from swarm.run.build import build_agents, build_one, problem_of
from swarm.run.engine import Engine
from swarm.run.spec import OneShot, RunSpec

RUN = "node"


def _plan(n=3, iterations=4) -> OneShot:
    return OneShot(scenario=CircleSwapConfig(n_agents=n, K=12), iterations=iterations)


def _tree(plan: OneShot, clock=None):
    """Nodes set up for `plan` on one loopback hub, and a forwarder out/<s>/<d>/<r> -> in/<d>/<s>/<r>."""
    hub = LoopbackHub()
    fwd = hub.bus()

    def forward(key: str, data: bytes) -> None:
        src, dst, rnd = parse_key(key).link
        fwd.put(in_key(RUN, dst, src, rnd), data)

    fwd.subscribe(f"swarm/{RUN}/out/**", forward)
    stop = ShutdownFlag(install=False)
    nodes = [AgentNode(hub.bus(), RUN, i, stop, clock=clock) for i in range(plan.scenario.n_agents)]
    for nd in nodes:
        nd.open()
        nd.setup({"config": RunSpec(plan).to_dict(), "n_agents": plan.scenario.n_agents})
    return hub, nodes


def _run_virtual(plan: OneShot, period_ns: int = 100_000_000):
    """Every node's PhaseScheduler driven in one thread: at each virtual moment, deliver and advance
    until nothing moves, then jump to the earliest next wake."""
    clock = VirtualClock(1_000_000_000)
    hub, nodes = _tree(plan, clock)
    run_clock = RunClock(clock.now_ns() + period_ns, period_ns)
    scheds = [nd.scheduler(run_clock, Phases(), plan.iterations) for nd in nodes]
    while not all(s.finished for s in scheds):
        moved = True
        while moved:
            moved = False
            for nd, s in zip(nodes, scheds):
                while not nd.inbox.empty():
                    nd._drain(None)
                    moved = True
                before = (s.t, s._phase)
                s.advance()
                moved |= (s.t, s._phase) != before
        wakes = [w for w in (s.advance() for s in scheds) if w is not None]
        if wakes:
            clock.advance_to(min(wakes))
    return hub, nodes, scheds


def test_build_one_matches_build_agents():
    plan = _plan(4)
    problem = problem_of(plan)
    ref = build_agents(problem, plan.admm)
    for i in range(4):
        a = build_one(problem, plan.admm, i)
        assert a.nbrs == ref[i].nbrs and a.holders == ref[i].holders
        np.testing.assert_array_equal(a.X, ref[i].X)


def test_run_clock_counter():
    c = RunClock(epoch_ns=1_000, period_ns=100)
    assert [c.counter(v) for v in (999, 1_000, 1_099, 1_100, 1_350)] == [-1, 0, 0, 1, 3]
    assert c.at(2, 0.5) == 1_250


def test_lock_step_nodes_equal_the_engine_in_virtual_time():
    plan = _plan(3, iterations=4)
    hub, nodes, scheds = _run_virtual(plan)
    assert [s.done for s in scheds] == [4, 4, 4] and all(s.late == 0 and s.late_messages == 0 for s in scheds)
    ref = build_agents(problem_of(plan), plan.admm)
    Engine(ref, DelayModel(DelayConfig())).run(plan.iterations)
    for nd, a in zip(nodes, ref):
        np.testing.assert_allclose(nd.agent.X, a.X, atol=1e-9, rtol=0)
        np.testing.assert_allclose(nd.agent.U, a.U, atol=1e-9, rtol=0)
    # messages carry the sender's counter; own links never leave the node
    outs = [decode(d, run=RUN, key=k) for k, d in hub.log if "/out/" in k]
    assert len(outs) == 4 * 3 * 2 * 2  # iterations x agents x 2 other agents x 2 rounds
    assert all(e.src != e.dst for e in outs)
    assert sorted({e.it for e in outs}) == [0, 1, 2, 3]
    # the metrics say when each phase could run: everything fresh, nothing waited for the deadline
    m = [decode(d, run=RUN, key=k).payload for k, d in hub.log if "/metrics/" in k]
    assert len(m) == 4 * 3 and not any(p["late"] or p["skipped"] for p in m)
    assert all(v == 0 for p in m for v in p["stale_gl"] + p["stale_lg"])


def test_a_late_agent_is_really_late():
    """On the wall clock: agent 2 overruns iteration 1 by 2.2 periods."""
    plan = _plan(3, iterations=5)
    period = 0.4
    hub, nodes = _tree(plan)
    orig = nodes[2].agent.local_update

    def late_update(t):
        out = orig(t)
        if t == 1:
            time.sleep(2.2 * period)  # stands for a solve that overruns the period
        return out

    nodes[2].agent.local_update = late_update
    clock = RunClock(time.time_ns() + int(0.05e9), int(period * 1e9))
    done: dict[int, int] = {}
    errors: list[BaseException] = []

    def work(nd):
        try:
            done[nd.id] = nd.iterate(clock, Phases(), plan.iterations)
        except BaseException as e:  # surfaced below
            errors.append(e)

    ths = [threading.Thread(target=work, args=(nd,), daemon=True) for nd in nodes]
    for th in ths:
        th.start()
    for th in ths:
        th.join(timeout=plan.iterations * period + 30)
    assert not errors, errors
    assert all(not th.is_alive() for th in ths)
    metrics = [decode(d, run=RUN, key=k) for k, d in hub.log if k.endswith("/metrics/2")]
    m2 = {e.payload["t"]: e.payload for e in metrics if e.kind == "metrics"}
    # agent 2 overran iteration 1 into period 3: iteration 2 is skipped
    assert m2[1]["late"] and m2[1]["skipped"] >= 1
    assert 2 not in m2
    assert done[2] < plan.iterations and done[0] == plan.iterations
    assert nodes[2].late >= 1
    # the others consumed agent 2's copies stale in iteration 2 (they held round 1's at best)
    m0 = {e.payload["t"]: e.payload for k, d in hub.log if k.endswith("/metrics/0") for e in [decode(d, run=RUN, key=k)] if e.kind == "metrics"}
    lg = dict(zip(m0[2]["stale_lg_src"], m0[2]["stale_lg"]))
    assert lg[2] >= 1 and lg[1] == 0
    # its messages of iteration 1 came after the phases of iteration 1 that were to use them
    assert nodes[0].late_messages >= 1 and nodes[1].late_messages >= 1
