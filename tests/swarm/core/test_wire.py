"""The envelope round-trips agent messages exactly and rejects every kind of bad input by reason."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from agent.messages import ConsensusMsg, CopyMsg, PlanMsg, from_envelope
from swarm.core.errors import MessageError
from swarm.core.keys import in_key, metrics_key, out_key
from swarm.core.wire import MAX_BYTES, Shapes, Stamper, decode, encode, encode_message

RUN = "r1"
SH = Shapes(K=3, nx=4, nu=2)


def _copy(src=1, dst=2, it=5):
    rng = np.random.default_rng(0)
    return CopyMsg(src, dst, it, rng.normal(size=(4, 4)), rng.normal(size=(3, 2)), rng.normal(size=(4, 4)), rng.normal(size=(3, 2)), 0.1, 0.001)


def test_copy_roundtrip_is_bit_exact():
    m = _copy()
    env = decode(encode_message(m, RUN, seq=7), run=RUN, key=out_key(RUN, 1, 2, "lg"), shapes=SH)
    assert (env.src, env.dst, env.it, env.seq, env.kind) == (1, 2, 5, 7, "copy")
    back = from_envelope(env)
    for a in ("x", "u", "y", "lam"):
        np.testing.assert_array_equal(getattr(back, a), getattr(m, a))
    assert (back.rho, back.mu) == (m.rho, m.mu)


def test_consensus_and_plan_roundtrip_on_in_keys():
    z, w = np.arange(16.0).reshape(4, 4), np.ones((3, 2))
    env = decode(encode_message(ConsensusMsg(3, 0, 2, z, w), RUN, 1), run=RUN, key=in_key(RUN, 0, 3, "gl"), shapes=SH)
    np.testing.assert_array_equal(from_envelope(env).z, z)
    env = decode(encode_message(PlanMsg(3, 0, 2, z, w), RUN, 1), run=RUN, key=in_key(RUN, 0, 3, "lg"), shapes=SH)
    assert isinstance(from_envelope(env), PlanMsg)


def test_stamper_seq_increases():
    st = Stamper(RUN, 4)
    seqs = [decode(st.make("status", 4, -1, {"state": "ready"}), run=RUN).seq for _ in range(3)]
    assert seqs == [1, 2, 3]


def _raw(**over):
    env = msgpack.unpackb(encode_message(_copy(), RUN, 1), raw=False)
    env.update(over)
    return msgpack.packb(env, use_bin_type=True)


def _reason(data, key=out_key(RUN, 1, 2, "lg"), shapes=SH, **kw):
    with pytest.raises(MessageError) as e:
        decode(data, run=RUN, key=key, shapes=shapes, **kw)
    return e.value.reason


def test_rejections_by_reason():
    good = encode_message(_copy(), RUN, 1)
    assert _reason(b"\xc1\xc1garbage") == "malformed"
    assert _reason(msgpack.packb([1, 2])) == "malformed"
    assert _reason(good, max_bytes=100) == "too_large"
    assert _reason(_raw(v=99)) == "version"
    assert _reason(_raw(run="other")) == "run"
    assert _reason(_raw(kind="nope")) == "kind"
    assert _reason(_raw(it="3")) == "schema"
    assert _reason(good, key=out_key(RUN, 9, 2, "lg")) == "key"  # src does not match the key
    assert _reason(good, key=out_key(RUN, 1, 2, "gl")) == "key"  # wrong round
    assert _reason(good, key=metrics_key(RUN, 1)) == "key"
    assert _reason(good, shapes=Shapes(K=4, nx=4, nu=2)) == "shape"
    env = msgpack.unpackb(good, raw=False)
    env["payload"]["x"]["data"] = env["payload"]["x"]["data"][:-8]
    assert _reason(msgpack.packb(env, use_bin_type=True)) == "shape"
    env = msgpack.unpackb(good, raw=False)
    del env["payload"]["rho"]
    assert _reason(msgpack.packb(env, use_bin_type=True)) == "schema"
    env = msgpack.unpackb(good, raw=False)
    env["payload"]["extra"] = 1
    assert _reason(msgpack.packb(env, use_bin_type=True)) == "schema"
    env = msgpack.unpackb(good, raw=False)
    env["payload"]["x"]["dtype"] = "<i8"
    assert _reason(msgpack.packb(env, use_bin_type=True)) == "dtype"


def test_non_finite_values_are_rejected():
    m = _copy()
    x = m.x.copy()
    x[1, 2] = np.nan
    bad = CopyMsg(1, 2, 5, x, m.u, m.y, m.lam, 0.1, 0.001)
    assert _reason(encode_message(bad, RUN, 1)) == "non_finite"
    bad = CopyMsg(1, 2, 5, m.x, m.u, m.y, m.lam, float("inf"), 0.001)
    assert _reason(encode_message(bad, RUN, 1)) == "non_finite"


def test_control_must_come_from_supervisor():
    data = encode("control", RUN, "someone", "all", -1, 1, {"cmd": "stop"})
    assert _reason(data, key=f"swarm/{RUN}/control") == "key"
    ok = encode("control", RUN, "up", "all", -1, 1, {"cmd": "start", "epoch_ns": 5, "period_ns": 10, "phases": [0.5, 0.8]})
    assert decode(ok, run=RUN, key=f"swarm/{RUN}/control").payload["phases"] == [0.5, 0.8]


def test_size_limit_default_allows_realistic_copies():
    rng = np.random.default_rng(1)
    K = 40
    m = CopyMsg(0, 1, 0, rng.normal(size=(K + 1, 4)), rng.normal(size=(K, 2)), rng.normal(size=(K + 1, 4)), rng.normal(size=(K, 2)), 1.0, 1.0)
    assert len(encode_message(m, RUN, 1)) < MAX_BYTES // 100
