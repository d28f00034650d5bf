"""`decode()` under hypothesis: any bytes, any msgpack value, any mutation of a valid envelope
either decodes to an Envelope or raises MessageError with a known reason, never anything else."""

from __future__ import annotations

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.messages import CopyMsg
from swarm.core.errors import MessageError
from swarm.core.keys import in_key, metrics_key, out_key
from swarm.core.wire import MAX_BYTES, Envelope, Shapes, Stamper, decode, encode

RUN = "fz"
SH = Shapes(K=3, nx=4, nu=2)
REASONS = {"malformed", "too_large", "version", "schema", "run", "kind", "dtype", "shape", "non_finite", "key"}
KEYS = [out_key(RUN, 1, 2, "lg"), in_key(RUN, 2, 1, "gl"), metrics_key(RUN, 1), f"swarm/{RUN}/control", f"swarm/{RUN}/decision/1/2/lg", f"swarm/{RUN}/sim/state", f"swarm/{RUN}/cmd/1", f"swarm/{RUN}/state/1", f"swarm/{RUN}/zzz", "other/x"]
SETTINGS = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _try(data, key=None, shapes=None) -> Envelope | None:
    try:
        env = decode(data, run=RUN, key=key, shapes=shapes)
    except MessageError as e:
        assert e.reason in REASONS, e.reason
        return None
    assert isinstance(env, Envelope)
    return env


# msgpack values of every type the unpacker can produce, nested (also maps with non-str keys)
_leaf = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(2**63), max_value=2**64 - 1), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8), st.binary(max_size=40), st.sampled_from(["copy", "state", "cmd", "metrics", "control", "<f8", "<f4", "|O", RUN]),
)
_value = st.recursive(_leaf, lambda c: st.one_of(st.lists(c, max_size=5), st.dictionaries(st.one_of(st.text(max_size=6), st.integers(-(2**63), 2**64 - 1), st.sampled_from(["dtype", "shape", "data", "v", "kind"])), c, max_size=5)), max_leaves=25)


@SETTINGS
@given(st.binary(max_size=300), st.sampled_from(KEYS + [None]))
def test_random_bytes(data, key):
    _try(data, key, SH)


@SETTINGS
@given(_value, st.sampled_from(KEYS + [None]))
def test_random_msgpack_values(v, key):
    _try(msgpack.packb(v, use_bin_type=True), key, SH)


def _valid_copy() -> dict:
    rng = np.random.default_rng(0)
    m = CopyMsg(1, 2, 5, rng.normal(size=(4, 4)), rng.normal(size=(3, 2)), rng.normal(size=(4, 4)), rng.normal(size=(3, 2)), 0.1, 0.001)
    return msgpack.unpackb(Stamper(RUN, 1).message(m), raw=False)


_FIELDS = ["v", "run", "src", "dst", "it", "seq", "sent", "kind", "payload"]


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(_FIELDS + ["payload.x", "payload.rho", "payload.x.shape", "payload.x.dtype", "payload.x.data", "payload.extra"]), _value, st.booleans()), min_size=1, max_size=4), st.sampled_from(KEYS[:3]))
def test_mutated_envelopes(edits, key):
    """A valid copy message with fields replaced by arbitrary values or deleted."""
    env = _valid_copy()
    for path, v, delete in edits:
        d, parts = env, path.split(".")
        for p in parts[:-1]:
            d = d.get(p) if isinstance(d, dict) else None
        if not isinstance(d, dict):
            continue
        if delete:
            d.pop(parts[-1], None)
        else:
            d[parts[-1]] = v
    got = _try(msgpack.packb(env, use_bin_type=True), key, SH)
    if got is not None:  # what decodes is what the schema promises: finite arrays of the pinned shapes
        for name, shape in (("x", (4, 4)), ("u", (3, 2)), ("y", (4, 4)), ("lam", (3, 2))):
            a = got.payload[name]
            assert a.shape == shape and a.dtype == np.float64 and np.all(np.isfinite(a))


@SETTINGS
@given(st.lists(st.integers(min_value=-(2**63), max_value=2**64 - 1), max_size=6), st.sampled_from(["<f8", "<f4"]), st.binary(max_size=64))
def test_array_headers(shape, dtype, data):
    """Arbitrary shapes (huge, negative, many dims) against arbitrary data lengths."""
    env = _valid_copy()
    env["payload"]["x"] = {"dtype": dtype, "shape": shape, "data": data}
    _try(msgpack.packb(env, use_bin_type=True), out_key(RUN, 1, 2, "lg"), None)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from([float("nan"), float("inf"), -float("inf")]), st.integers(0, 15))
def test_non_finite_entry_anywhere_is_rejected(bad, pos):
    env = _valid_copy()
    a = np.frombuffer(env["payload"]["x"]["data"], "<f8").copy()
    a[pos] = bad
    env["payload"]["x"]["data"] = a.tobytes()
    try:
        decode(msgpack.packb(env, use_bin_type=True), run=RUN, key=out_key(RUN, 1, 2, "lg"), shapes=SH)
    except MessageError as e:
        assert e.reason == "non_finite"
    else:
        raise AssertionError("a non-finite entry decoded")


def test_too_large_is_rejected_before_parsing():
    big = encode("plan", RUN, 1, 2, 0, 1, {"x": np.zeros((MAX_BYTES // 8 + 8, 1)), "u": np.zeros((1, 1))})
    try:
        decode(big, run=RUN)
    except MessageError as e:
        assert e.reason == "too_large"
    else:
        raise AssertionError("an oversized message decoded")
