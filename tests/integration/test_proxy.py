"""The proxy over real Zenoh sessions on loopback: its decisions are the delay model's, messages are
held d*T, dropped ones never arrive, and bad input is counted and not forwarded."""

from __future__ import annotations

import threading
import time
from collections import defaultdict

import numpy as np
import pytest
import zenoh

from agent.messages import ConsensusMsg
from bridge.delay import DelayConfig, DelayModel
from bridge.proxy import Proxy
from swarm.core.keys import out_key
from swarm.core.transport import ZenohBus, client_config, router_config
from swarm.core.wire import decode, encode_message
from tests.integration.util import free_port, wait_for

RUN = "px"
T = 0.05  # period of the test: delays of 1..2 periods are 50..100 ms


@pytest.fixture
def sessions():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(router_config(ep))
    proxy_s = zenoh.open(client_config(ep))
    agent_s = zenoh.open(client_config(ep))
    yield router, proxy_s, agent_s
    for s in (agent_s, proxy_s, router):
        s.close()


def _run_proxy(proxy: Proxy, stop: threading.Event) -> threading.Thread:
    def loop():
        while not stop.is_set():
            proxy.step(0.02)

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    return th


def test_decisions_delays_and_drops(sessions):
    router, proxy_s, agent_s = sessions
    cfg = DelayConfig(delay_prob=0.5, max_delay=2, drop_prob=0.2, seed=11)
    proxy = Proxy(ZenohBus(proxy_s), RUN, cfg, T, log_decisions=True)
    proxy.start()
    arrivals: dict[tuple, float] = {}
    decisions: list[dict] = []
    lock = threading.Lock()

    def on_in(sample):
        env = decode(sample.payload.to_bytes(), run=RUN, key=str(sample.key_expr))
        with lock:
            arrivals[(env.src, env.dst, env.it)] = time.monotonic()

    def on_dec(sample):
        env = decode(sample.payload.to_bytes(), run=RUN, key=str(sample.key_expr))
        with lock:
            decisions.append(env.payload)

    subs = [agent_s.declare_subscriber(f"swarm/{RUN}/in/**", on_in), agent_s.declare_subscriber(f"swarm/{RUN}/decision/**", on_dec)]
    stop = threading.Event()
    th = _run_proxy(proxy, stop)
    # the proxy's subscription must be known to the router before we publish
    pub0 = agent_s.declare_publisher(out_key(RUN, 0, 1, "gl"), congestion_control=zenoh.CongestionControl.BLOCK)
    wait_for(lambda: pub0.matching_status, 5, "the proxy's subscription")
    z, w = np.zeros((3, 4)), np.zeros((2, 2))
    sent_at: dict[tuple, float] = {}
    links = [(s, d) for s in range(4) for d in range(4) if s != d]
    n_it = 12
    seq = dict.fromkeys(range(4), 0)  # every sender's seq grows across its messages (a repeated one is a replay)
    for it in range(n_it):
        for s, d in links:
            sent_at[(s, d, it)] = time.monotonic()
            seq[s] += 1
            agent_s.put(out_key(RUN, s, d, "gl"), encode_message(ConsensusMsg(s, d, it, z, w), RUN, seq[s]), congestion_control=zenoh.CongestionControl.BLOCK)
    total = n_it * len(links)
    model = DelayModel(cfg, record=False)
    expect = {(s, d, it): model.decide("gl", s, d, it) for it in range(n_it) for s, d in links}
    n_arrive = sum(not e.dropped for e in expect.values())
    wait_for(lambda: len(decisions) == total and len(arrivals) == n_arrive, 10, "all decisions and deliveries")
    stop.set()
    th.join(2)
    for s in subs:
        s.undeclare()
    # the proxy's realisation is the model's, keyed by the message's own iteration counter
    assert {(p["src"], p["dst"], p["it"]): (p["delay"], p["dropped"]) for p in decisions} == {k: (e.delay, e.dropped) for k, e in expect.items()}
    assert set(arrivals) == {k for k, e in expect.items() if not e.dropped}
    # held d*T: a delayed message arrives no earlier than d*T after it was sent, an undelayed one well before T
    by_delay = defaultdict(list)
    for k, t_arr in arrivals.items():
        by_delay[expect[k].delay].append(t_arr - sent_at[k])
    assert set(by_delay) == {0, 1, 2}
    for d, lat in by_delay.items():
        assert min(lat) >= d * T - 1e-3, (d, min(lat))
        assert max(lat) < d * T + 0.5 * T + 0.2, (d, max(lat))  # loose upper bound: 2 loaded cores
    st = proxy.stats()
    assert (st["received"], st["dropped"], st["forwarded"]) == (total, total - n_arrive, n_arrive)
    assert st["delayed"] == sum(e.delay > 0 and not e.dropped for e in expect.values())
    proxy.bus.close()


def test_bad_messages_are_counted_not_forwarded(sessions):
    router, proxy_s, agent_s = sessions
    proxy = Proxy(ZenohBus(proxy_s), RUN, DelayConfig(), T)
    proxy.start()
    got = []
    sub = agent_s.declare_subscriber(f"swarm/{RUN}/in/**", lambda s: got.append(str(s.key_expr)))
    stop = threading.Event()
    th = _run_proxy(proxy, stop)
    pub = agent_s.declare_publisher(out_key(RUN, 0, 1, "gl"), congestion_control=zenoh.CongestionControl.BLOCK)
    wait_for(lambda: pub.matching_status, 5, "the proxy's subscription")
    z, w = np.zeros((3, 4)), np.zeros((2, 2))
    good = encode_message(ConsensusMsg(0, 1, 0, z, w), RUN, 1)
    agent_s.put(out_key(RUN, 0, 1, "gl"), b"not msgpack at all")
    agent_s.put(out_key(RUN, 2, 1, "gl"), good)  # src does not match the key
    agent_s.put(out_key(RUN, 0, 1, "lg"), good)  # wrong round for a consensus message
    bad_z = z.copy()
    bad_z[0, 0] = np.inf
    agent_s.put(out_key(RUN, 0, 1, "gl"), encode_message(ConsensusMsg(0, 1, 0, bad_z, w), RUN, 2))
    agent_s.put(out_key(RUN, 0, 1, "gl"), good)
    wait_for(lambda: proxy.stats()["received"] == 5 and len(got) == 1, 5, "the proxy to handle five messages")
    stop.set()
    th.join(2)
    sub.undeclare()
    proxy.bus.close()
    assert got == [f"swarm/{RUN}/in/1/0/gl"]
    assert proxy.stats()["rejected"] == {"malformed": 1, "key": 2, "non_finite": 1}


def test_decisions_are_published_only_when_asked(sessions):
    """Without --log-decisions the proxy publishes no decision: they are the delay model's, a
    function of the seed and the message, and replay recomputes them."""
    router, proxy_s, agent_s = sessions
    proxy = Proxy(ZenohBus(proxy_s), RUN, DelayConfig(delay_prob=0.5, max_delay=2, seed=3), T)
    proxy.start()
    got, dec = [], []
    subs = [agent_s.declare_subscriber(f"swarm/{RUN}/in/**", lambda s: got.append(1)), agent_s.declare_subscriber(f"swarm/{RUN}/decision/**", lambda s: dec.append(1))]
    stop = threading.Event()
    th = _run_proxy(proxy, stop)
    pub = agent_s.declare_publisher(out_key(RUN, 0, 1, "gl"), congestion_control=zenoh.CongestionControl.BLOCK)
    wait_for(lambda: pub.matching_status, 5, "the proxy's subscription")
    z, w = np.zeros((3, 4)), np.zeros((2, 2))
    for it in range(10):
        pub.put(encode_message(ConsensusMsg(0, 1, it, z, w), RUN, it + 1))
    wait_for(lambda: len(got) == 10, 5, "ten deliveries")
    stop.set()
    th.join(2)
    for s in subs:
        s.undeclare()
    proxy.bus.close()
    assert dec == [] and proxy.stats()["delayed"] > 0
