"""The proxy holds a delayed message for delay x T, with T the run's period from the start message
(with --period-ms auto it is chosen after the proxy was spawned)."""

from __future__ import annotations

from bridge.delay import DelayConfig
from bridge.proxy import Proxy
from swarm.core.keys import SUPERVISOR, control_key
from swarm.core.transport import LoopbackHub
from swarm.core.wire import Stamper


_UP: dict[str, Stamper] = {}  # one supervisor per run: its seqs grow (a repeated seq is a replay, dropped)


def _up(run: str) -> Stamper:
    return _UP.setdefault(run, Stamper(run, SUPERVISOR))


def _start(proxy: Proxy, run: str, period_ns) -> None:
    body = {"cmd": "start", "epoch_ns": 0, "period_ns": period_ns, "iterations": 3, "phases": [0.7, 0.9], "n_agents": 2}
    proxy._on_control(control_key(run), _up(run).make("control", "all", -1, body))


def test_the_start_message_sets_the_period_of_the_delays():
    hub = LoopbackHub()
    p = Proxy(hub.bus(), "r", DelayConfig(0.5, 2, 0.0, 0), period_s=0.15)
    p.start()
    assert p.queue.period_s == 0.15
    _start(p, "r", 135_000_000)
    assert p.queue.period_s == 0.135


def test_a_start_from_anyone_else_or_without_a_period_changes_nothing():
    hub = LoopbackHub()
    p = Proxy(hub.bus(), "r", DelayConfig(0.5, 2, 0.0, 0), period_s=0.15)
    p.start()
    forged = {"cmd": "start", "period_ns": 1}
    p._on_control(control_key("r"), Stamper("r", 0).make("control", "all", -1, forged))  # an agent is no supervisor
    _start(p, "r", None)
    assert p.queue.period_s == 0.15


def test_a_period_control_lengthens_the_delays_while_running():
    hub = LoopbackHub()
    p = Proxy(hub.bus(), "r", DelayConfig(0.5, 2, 0.0, 0), period_s=0.15)
    p.start()
    _start(p, "r", 130_000_000)
    p._on_control(control_key("r"), _up("r").make("control", "all", -1, {"cmd": "period", "period_ns": 195_000_000}))
    assert p.queue.period_s == 0.195
