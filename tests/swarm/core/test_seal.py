"""The run's seal: a message opens only with its own key, on its own key expression, once."""

from __future__ import annotations

import threading

import pytest
import zenoh

from swarm.core.errors import ConfigError, MessageError
from swarm.core.seal import KEY_ENV, Replays, RunKey, key_from_env
from swarm.core.transport import ZenohBus, client_config, free_loopback_port, router_config
from swarm.core.wire import Stamper

KEY = "swarm/r/out/0/1/lg"


def test_a_sealed_message_opens_on_its_key_and_nothing_else():
    k = RunKey.new()
    data = Stamper("r", 0).make("status", "up", -1, {"state": "joined"})
    tag = k.tag(KEY, data)
    k.check(KEY, data, tag)  # opens
    with pytest.raises(MessageError) as e:
        k.check(KEY, data, None)
    assert e.value.reason == "unsigned"
    for key, body, t in [
        ("swarm/r/in/1/0/lg", data, tag),  # moved to another key (past the proxy)
        (KEY, data[:-1] + bytes([data[-1] ^ 1]), tag),  # one bit of the body changed
        (KEY, data, tag[:-1] + bytes([tag[-1] ^ 1])),  # one bit of the tag changed
        (KEY, data, RunKey.new().tag(KEY, data)),  # sealed with another run's key
        (KEY, data, tag[:8]),  # a short tag
    ]:
        with pytest.raises(MessageError) as e:
            k.check(key, body, t)
        assert e.value.reason == "forged"


def test_the_key_is_64_hex_digits_and_comes_from_the_environment(monkeypatch):
    k = RunKey.new()
    assert RunKey.from_hex(k.hex).tag(KEY, b"x") == k.tag(KEY, b"x")
    for bad in ("", "zz" * 32, k.hex[:-2]):
        with pytest.raises(ConfigError) as e:
            RunKey.from_hex(bad)
        assert "64 hex digits" in str(e.value)
    monkeypatch.delenv(KEY_ENV, raising=False)
    assert key_from_env() is None
    monkeypatch.setenv(KEY_ENV, k.hex)
    assert key_from_env().hex == k.hex


def test_a_repeated_seq_is_a_replay_per_sender_and_old_ones_too():
    r = Replays(window=10)
    r.check(0, 5)
    r.check(1, 5)  # another sender's seq 5
    r.check(0, 3)  # out of order (a delayed message): new
    for src, seq in [(0, 5), (0, 3), (1, 5)]:
        with pytest.raises(MessageError) as e:
            r.check(src, seq)
        assert e.value.reason == "replayed"
    r.check(0, 40)
    with pytest.raises(MessageError):
        r.check(0, 30)  # further below the newest than the window: not told apart from a replay
    r.check(0, 31)
    for s in range(41, 100):
        r.check(0, s)
    assert len(r._seen[(0, 0)][1]) <= 2 * r.window + 1  # the memory is bounded
    r.check(0, (3 << 32) | 1)  # a restarted sender (incarnation 3) counts anew ...
    r.check(0, 100)  # ... and its earlier life's messages still in flight are no replays
    with pytest.raises(MessageError):
        r.check(0, (3 << 32) | 1)


def test_a_sealed_bus_takes_its_own_run_s_messages_and_refuses_a_stranger_s():
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    k = RunKey.new()
    got, refused, done = [], [], threading.Event()
    with zenoh.open(router_config(ep)) as _router, zenoh.open(client_config(ep)) as a, zenoh.open(client_config(ep)) as b, zenoh.open(client_config(ep)) as c:
        rx = ZenohBus(a, k, reject=lambda key, err: refused.append((key, err.reason)))
        rx.subscribe("swarm/r/**", lambda key, data: (got.append((key, data)), done.set() if data == b"last" else None))
        blind = ZenohBus(c)  # no key: takes everything, and notes that the run seals
        seen_blind = []
        blind.subscribe("swarm/r/**", lambda key, data: seen_blind.append(data))
        tx, stranger = ZenohBus(b, k), ZenohBus(b)
        # until both subscriptions have reached the router (puts before that would find none)
        wait = threading.Event()
        for _ in range(200):
            if any(d == b"ping" for _, d in got) and b"ping" in seen_blind:
                break
            tx.put("swarm/r/ping", b"ping")
            wait.wait(0.05)
        got.clear(), seen_blind.clear()
        stranger.put(KEY, b"forged")
        tx.put(KEY, b"true")
        other = ZenohBus(b, RunKey.new())
        other.put(KEY, b"another run's")
        tx.put("swarm/r/in/1/0/lg", b"last")
        assert done.wait(10)
        rx.close(), blind.close(), tx.close(), stranger.close(), other.close()
    assert got == [(KEY, b"true"), ("swarm/r/in/1/0/lg", b"last")]
    assert refused == [(KEY, "unsigned"), (KEY, "forged")]
    assert blind.sealed_seen and len(seen_blind) == 4
