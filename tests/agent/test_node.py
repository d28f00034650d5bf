"""The agent node's loop without Zenoh: nodes in threads on a fake bus (zero delay, in-memory).

Checks the wall-clock schedule reproduces the in-process engine exactly, and that an
agent that overruns its period is really late: it skips iterations and its peers
measure the staleness of its messages.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from agent.node import AgentNode, Clock
from swarm.run.build import build_one
from bridge.delay import DelayConfig, DelayModel
from sim.scenarios.trajopt import CircleSwapConfig, circle_swap
from swarm.run.engine import Engine
from swarm.core.wire import decode
from swarm.run.build import build_agents
from swarm.run.spec import OneShot
from swarm.core.lifecycle import ShutdownFlag
from swarm.run.spec import Phases, RunSpec


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._d = data

    def to_bytes(self) -> bytes:
        return self._d


class _Sample:
    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr, self.payload = key, _Payload(data)


class FakeBus:
    """Routes out/<src>/<dst>/<r> straight to in/<dst>/<src>/<r>; everything else to prefix subscribers."""

    def __init__(self) -> None:
        self.subs: list[tuple[str, object]] = []
        self.roster_subs: list[tuple[str, object]] = []  # liveliness subscribers (tests deliver roster changes)
        self.log: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

    def put(self, key: str, data: bytes) -> None:
        with self.lock:
            self.log.append((key, data))
        parts = key.split("/")
        if parts[2] == "out":
            src, dst, rnd = parts[3:]
            key = "/".join(parts[:2] + ["in", dst, src, rnd])
        for pattern, cb in list(self.subs):
            if key == pattern or (pattern.endswith("/**") and key.startswith(pattern[:-2])):
                cb(_Sample(key, data))

    def session(self) -> "FakeSession":
        return FakeSession(self)


class _Handle:
    def undeclare(self) -> None:
        pass


class _Pub(_Handle):
    def __init__(self, bus: FakeBus, key: str) -> None:
        self.bus, self.key = bus, key

    def put(self, data: bytes) -> None:
        self.bus.put(self.key, data)


class _Liveliness:
    def __init__(self, bus: FakeBus | None = None) -> None:
        self.bus = bus

    def declare_token(self, key):
        return _Handle()

    def declare_subscriber(self, key, cb, history=False):
        if self.bus is not None:
            self.bus.roster_subs.append((key, cb))
        return _Handle()


class FakeSession:
    def __init__(self, bus: FakeBus) -> None:
        self.bus = bus

    def declare_subscriber(self, key, cb):
        self.bus.subs.append((key, cb))
        return _Handle()

    def declare_publisher(self, key, congestion_control=None):
        return _Pub(self.bus, key)

    def liveliness(self):
        return _Liveliness(self.bus)


RUN = "node"


def _plan(n=3, iterations=4) -> OneShot:
    return OneShot(scenario=CircleSwapConfig(n_agents=n, K=12), iterations=iterations)


def _run_nodes(plan: OneShot, period_s: float, slow: dict[int, float] | None = None):
    bus = FakeBus()
    stop = ShutdownFlag(install=False)
    nodes = [AgentNode(bus.session(), RUN, i, stop) for i in range(plan.scenario.n_agents)]
    for nd in nodes:
        nd.open()
        nd.setup({"config": RunSpec(plan).to_dict(), "n_agents": plan.scenario.n_agents})
        for i, extra in (slow or {}).items():
            if nd.id == i:
                orig = nd.agent.local_update

                def late_update(t, orig=orig, extra=extra):
                    out = orig(t)
                    if t == 1:
                        time.sleep(extra)  # stands for a solve that overruns the period
                    return out

                nd.agent.local_update = late_update
    clock = Clock(time.time_ns() + int(0.05e9), int(period_s * 1e9), Phases())
    done: dict[int, int] = {}
    errors: list[BaseException] = []

    def work(nd):
        try:
            done[nd.id] = nd.iterate(clock, plan.iterations)
        except BaseException as e:  # surfaced below
            errors.append(e)

    ths = [threading.Thread(target=work, args=(nd,), daemon=True) for nd in nodes]
    for th in ths:
        th.start()
    for th in ths:
        th.join(timeout=plan.iterations * period_s + 30)
    assert not errors, errors
    assert all(not th.is_alive() for th in ths)
    return nodes, done, bus


def test_build_one_matches_build_agents():
    plan = _plan(4)
    problem = circle_swap(plan.scenario, seed=plan.seed)
    ref = build_agents(problem, plan.admm)
    for i in range(4):
        a = build_one(problem, plan.admm, i)
        assert a.nbrs == ref[i].nbrs and a.holders == ref[i].holders
        np.testing.assert_array_equal(a.X, ref[i].X)


def test_clock_counter():
    c = Clock(epoch_ns=1_000, period_ns=100, phases=Phases())
    assert [c.counter(v) for v in (999, 1_000, 1_099, 1_100, 1_350)] == [-1, 0, 0, 1, 3]
    assert c.at(2, 0.5) == 1_250


def test_lock_step_nodes_equal_the_engine():
    plan = _plan(3, iterations=4)
    nodes, done, bus = _run_nodes(plan, period_s=0.4)
    assert done == {0: 4, 1: 4, 2: 4}
    problem = circle_swap(plan.scenario, seed=plan.seed)
    ref = build_agents(problem, plan.admm)
    Engine(ref, DelayModel(DelayConfig())).run(plan.iterations)
    for nd, a in zip(nodes, ref):
        np.testing.assert_allclose(nd.agent.X, a.X, atol=1e-9, rtol=0)
        np.testing.assert_allclose(nd.agent.U, a.U, atol=1e-9, rtol=0)
        assert nd.late == 0
    # messages carry the sender's counter; own links never leave the node
    outs = [decode(d, run=RUN, key=k) for k, d in bus.log if "/out/" in k]
    assert len(outs) == 4 * 3 * 2 * 2  # iterations x agents x 2 other agents x 2 rounds
    assert all(e.src != e.dst for e in outs)
    assert sorted({e.it for e in outs}) == [0, 1, 2, 3]


def test_a_late_agent_is_really_late():
    plan = _plan(3, iterations=5)
    period = 0.4
    nodes, done, bus = _run_nodes(plan, period_s=period, slow={2: 2.2 * period})
    metrics = [decode(d, run=RUN, key=k) for k, d in bus.log if k.endswith("/metrics/2")]
    m2 = {e.payload["t"]: e.payload for e in metrics if e.kind == "metrics"}
    # agent 2 overran iteration 1 into period 3: iteration 2 is skipped
    assert m2[1]["late"] and m2[1]["skipped"] >= 1
    assert 2 not in m2
    assert done[2] < plan.iterations and done[0] == plan.iterations
    assert nodes[2].late >= 1
    # the others consumed agent 2's copies stale in iteration 2 (they held round 1's at best)
    m0 = {e.payload["t"]: e.payload for k, d in bus.log if k.endswith("/metrics/0") for e in [decode(d, run=RUN, key=k)] if e.kind == "metrics"}
    lg = dict(zip(m0[2]["stale_lg_src"], m0[2]["stale_lg"]))
    assert lg[2] >= 1 and lg[1] == 0
