"""The wire format of every Zenoh message and the one validating decoder.

A message is a msgpack map `{v, run, src, dst, it, seq, sent, kind, payload}`; numpy
arrays travel as `{dtype, shape, data}` with little-endian raw bytes. Every process
decodes with `decode()`, which raises `MessageError(reason)` for anything it would not
trust (size, schema, version, run, key mismatch, shapes, non-finite values); callers
drop the message and count it by `reason`, they never crash on input.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Protocol

import msgpack
import numpy as np

from swarm.core.errors import MessageError
from swarm.core.keys import AGENT_KINDS, SIM, SUPERVISOR, is_proxy

__all__ = [
    "FUTURE_SLACK",
    "MAX_AGE",
    "MAX_BYTES",
    "VERSION",
    "Envelope",
    "RejectCounter",
    "Shapes",
    "Stamper",
    "WireMessage",
    "decode",
    "encode",
    "encode_message",
    "outside_window",
    "peek_header",
]

VERSION = 1
MAX_BYTES = 1 << 20  # 1 MiB: a copy message of K=40 double integrators is ~4 KiB

# field type codes: f float (finite), i int, s str, b bool, A float ndarray (finite),
# li list of int, lf list of finite float, m map with str keys, mi map str -> int
_SCHEMAS: dict[str, dict[str, tuple[str, bool]]] = {
    "copy": {"x": ("A", True), "u": ("A", True), "y": ("A", True), "lam": ("A", True), "rho": ("f", True), "mu": ("f", True)},
    "consensus": {"z": ("A", True), "w": ("A", True)},
    "plan": {"x": ("A", True), "u": ("A", True)},
    # sim -> agent: observed state and sim time (per robot on state/<id>, or every robot's on
    # sim/state with the MPC step, goals, the step's iteration epoch and the run's progress);
    # agent -> sim: control to apply, the plan (horizon states) and whether the local solve was ok
    "state": {
        "x": ("A", True),
        "t": ("f", True),
        "step": ("i", False),
        "goals": ("A", False),
        "done": ("b", False),
        "epoch_ns": ("i", False),  # wall time at which this step's first ADMM iteration starts
        "reached": ("i", False),
        "fallbacks": ("i", False),
        "reason": ("s", False),
        "active": ("li", False),  # robots whose agents plan this step (the others are held in fallback)
        "period_ns": ("i", False),  # the iteration period of this step (lock-step MPC may lengthen it)
    },
    # join: the first command of an agent that (re)joins mid-run (ok false: fallback this step)
    # u_nom, safety*: what the robot's safety filter did (agent/safety.py): the plan's first
    # input, pass / filter / brake, the change (range-scaled) and its CPU time
    "cmd": {
        "u": ("A", True), "x": ("A", False), "t": ("f", True), "step": ("i", False), "ok": ("b", False), "join": ("b", False),
        "u_nom": ("A", False), "safety": ("s", False), "safety_delta": ("f", False), "safety_ms": ("f", False),
    },
    # sim -> supervisor at the end of an MPC run: executed trajectories and the sim's metrics
    "sim_final": {"x": ("A", True), "u": ("A", True), "goals": ("A", True), "metrics": ("m", True), "rejected": ("mi", True)},
    "metrics": {
        "t": ("i", True),
        "primal": ("f", True),
        "dual": ("f", True),
        "stale_gl": ("li", True),
        "stale_gl_src": ("li", True),
        "stale_lg": ("li", True),
        "stale_lg_src": ("li", True),
        "solve_ms": ("lf", True),
        "rho": ("lf", True),
        "compute_ms": ("f", True),  # local + global + dual update, this iteration
        "comm_ms": ("f", True),  # transport the agent waited on: last fresh message of each round
        "wait_ms": ("f", True),  # idle time waiting for messages or the phase deadline
        "cpu_ms": ("f", False),  # the agent process's CPU time over the iteration (all threads), not wall
        "capped": ("i", False),  # local solves of the iteration stopped at their deadline
        "late": ("b", True),  # the local update overran the period
        "skipped": ("i", True),  # iterations skipped because this one overran
        "sent": ("i", True),
        "received": ("i", True),
    },
    "status": {"state": ("s", True), "detail": ("s", False), "warmup_ms": ("lf", False)},  # warmup_ms: on ready, when asked
    "final": {
        "x": ("A", True),
        "u": ("A", True),
        "sent": ("i", True),
        "received": ("i", True),
        "rejected": ("mi", True),
        "iterations": ("i", True),
        "late": ("i", True),
        "failures": ("i", True),
        "capped": ("i", False),  # local solves stopped at their deadline (Phases.solve_by)
        "late_messages": ("i", False),  # agent messages that arrived after the phase that was to use them
    },
    "control": {
        "cmd": ("s", True),
        "config": ("m", False),
        "n_agents": ("i", False),
        "epoch_ns": ("i", False),
        "period_ns": ("i", False),
        "iterations": ("i", False),
        "phases": ("lf", False),
        "reason": ("s", False),
        "deploy": ("m", False),  # on finish: the supervisor's facts the recording cannot see otherwise
        "to": ("i", False),  # setup / start for one agent only: one that rejoins a running run
        "code": ("i", False),  # on verdict: the run's exit code, for the agents that joined it
        "warmup": ("i", False),  # on setup: iterations each agent times alone before it is ready (--period-ms auto)
    },
    "decision": {"round": ("s", True), "src": ("i", True), "dst": ("i", True), "it": ("i", True), "delay": ("i", True), "dropped": ("b", True)},
    "proxy_stats": {"received": ("i", True), "forwarded": ("i", True), "dropped": ("i", True), "delayed": ("i", True), "rejected": ("mi", True)},
}

_METRIC_KINDS = {"metrics", "status", "final", "proxy_stats", "sim_final"}
_ARRAY_DTYPES = {"<f8", "<f4"}
_HEADER = ("v", "run", "src", "dst", "it", "seq", "sent", "kind", "payload")


@dataclass(frozen=True)
class Shapes:
    """Expected array shapes of the agent messages of one problem (horizon K, state nx, input nu);
    `n` (robots) pins the shapes of the sim's all-robot state message."""

    K: int
    nx: int
    nu: int
    n: int | None = None

    def of(self, kind: str, name: str) -> tuple[int, ...] | None:
        traj = {"x": (self.K + 1, self.nx), "y": (self.K + 1, self.nx), "z": (self.K + 1, self.nx), "u": (self.K, self.nu), "lam": (self.K, self.nu), "w": (self.K, self.nu)}
        if kind in ("copy", "consensus", "plan", "final"):
            return traj.get(name)
        if kind == "state":
            if name in ("x", "goals"):
                return (self.nx,) if self.n is None else (self.n, self.nx)
            return None
        if kind == "cmd":
            return {"u": (self.nu,), "u_nom": (self.nu,), "x": (self.K + 1, self.nx)}.get(name)
        return None


@dataclass(frozen=True)
class Envelope:
    v: int
    run: str
    src: int | str
    dst: int | str
    it: int
    seq: int
    sent: int
    kind: str
    payload: dict[str, Any] = field(repr=False)


# ---- encoding ---------------------------------------------------------------------------------


def _pack_value(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        a = np.ascontiguousarray(v, dtype="<f8")
        return {"dtype": "<f8", "shape": list(a.shape), "data": a.tobytes()}
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if isinstance(v, dict):
        return {str(k): _pack_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_pack_value(x) for x in v]
    return v


def encode(kind: str, run: str, src: int | str, dst: int | str, it: int, seq: int, payload: dict[str, Any], sent_ns: int | None = None) -> bytes:
    """One envelope as msgpack bytes; arrays become little-endian float64 raw bytes."""
    if kind not in _SCHEMAS:
        raise MessageError("kind", f"cannot encode unknown kind {kind!r}")
    env = {
        "v": VERSION,
        "run": run,
        "src": src,
        "dst": dst,
        "it": int(it),
        "seq": int(seq),
        "sent": int(time.time_ns() if sent_ns is None else sent_ns),
        "kind": kind,
        "payload": _pack_value(payload),
    }
    return msgpack.packb(env, use_bin_type=True)


class WireMessage(Protocol):
    """What an agent message (agent/messages.py) offers the wire: its header and its payload."""

    kind: str
    src: int
    dst: int
    it: int

    def payload(self) -> dict[str, Any]: ...


def encode_message(msg: WireMessage, run: str, seq: int, sent_ns: int | None = None) -> bytes:
    """An agent message (copy / consensus / plan) in its envelope."""
    if getattr(msg, "kind", None) not in AGENT_KINDS:
        raise MessageError("kind", f"not an agent message: {type(msg).__name__}")
    return encode(msg.kind, run, msg.src, msg.dst, msg.it, seq, msg.payload(), sent_ns)


class Stamper:
    """Stamps the messages of one sender: run id, source, a monotonically increasing seq.

    A sender restarted mid-run passes its incarnation k: its seqs are k << 32 | 1, 2, ...,
    so the recorder's gap count (swarm/recorder/seqs.py) tells the incarnations apart."""

    def __init__(self, run: str, src: int | str, incarnation: int = 0) -> None:
        self.run, self.src = run, src
        self.seq = int(incarnation) << 32
        self._lock = threading.Lock()

    def _next(self) -> int:
        with self._lock:
            self.seq += 1
            return self.seq

    def message(self, msg: WireMessage) -> bytes:
        return encode_message(msg, self.run, self._next())

    def make(self, kind: str, dst: int | str, it: int, payload: dict[str, Any]) -> bytes:
        return encode(kind, self.run, self.src, dst, it, self._next(), payload)


class RejectCounter:
    """Counts dropped messages by reason (thread-safe: Zenoh callbacks run on their own threads)."""

    def __init__(self) -> None:
        self._c: Counter[str] = Counter()
        self._lock = threading.Lock()
        self.last: str = ""

    def add(self, err: MessageError) -> None:
        with self._lock:
            self._c[err.reason] += 1
            self.last = str(err)

    def as_dict(self) -> dict[str, int]:
        with self._lock:
            return dict(self._c)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._c.values())


# ---- counter windows ------------------------------------------------------------------------------

# A message that decodes may still carry an iteration or step counter its receiver has no use
# for: one at most FUTURE_SLACK ahead of the receiver's own (clock skew, a faster peer) and at
# most MAX_AGE behind it (the proxy delays by a few periods) is taken. Outside, it is dropped and
# counted as "future" / "stale": a counter far ahead would otherwise become the newest stamp
# and hide every genuine message after it; one far behind carries nothing usable.
FUTURE_SLACK = 2
MAX_AGE = 32


def outside_window(x: int, now: int, ahead: int = FUTURE_SLACK, behind: int = MAX_AGE) -> str | None:
    """"future" / "stale" when counter `x` is outside `now - behind .. now + ahead`, else None."""
    if x > now + ahead:
        return "future"
    if x < now - behind:
        return "stale"
    return None


# ---- decoding -----------------------------------------------------------------------------------


def _finite(x: float) -> bool:
    return math.isfinite(x)


def _check_int(v: Any, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise MessageError("schema", f"{what} must be an int, got {type(v).__name__}")
    return v


def _decode_array(v: Any, kind: str, name: str, shapes: Shapes | None) -> np.ndarray:
    if not isinstance(v, dict) or set(v) != {"dtype", "shape", "data"}:
        raise MessageError("schema", f"{kind}.{name} must be an array map {{dtype, shape, data}}")
    dt, shape, data = v["dtype"], v["shape"], v["data"]
    if not isinstance(dt, str) or dt not in _ARRAY_DTYPES:
        raise MessageError("dtype", f"{kind}.{name} dtype {dt!r} not in {sorted(_ARRAY_DTYPES)}")
    if not isinstance(shape, list) or len(shape) > 4 or not all(type(s) is int and s >= 0 for s in shape):  # bool is not int here
        raise MessageError("shape", f"{kind}.{name} shape {shape!r} is not a list of <= 4 non-negative ints")
    if not isinstance(data, bytes):
        raise MessageError("schema", f"{kind}.{name} data must be bytes")
    dtype = np.dtype(dt)
    n = math.prod(shape)  # exact on Python ints: np.prod overflows int64 on a hostile shape
    if len(data) != n * dtype.itemsize:
        raise MessageError("shape", f"{kind}.{name}: {len(data)} bytes for shape {shape} of {dt}")
    want = shapes.of(kind, name) if shapes is not None else None
    if want is not None and tuple(shape) != want:
        raise MessageError("shape", f"{kind}.{name} shape {tuple(shape)}, expected {want}")
    a = np.frombuffer(data, dtype=dtype).reshape(shape).astype(np.float64)
    if not np.isfinite(a).all():
        raise MessageError("non_finite", f"{kind}.{name} has non-finite entries")
    return a


def _decode_field(code: str, v: Any, kind: str, name: str, shapes: Shapes | None) -> Any:
    what = f"{kind}.{name}"
    if code == "A":
        return _decode_array(v, kind, name, shapes)
    if code == "f":
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise MessageError("schema", f"{what} must be a number")
        if not _finite(float(v)):
            raise MessageError("non_finite", f"{what}={v}")
        return float(v)
    if code == "i":
        return _check_int(v, what)
    if code == "s":
        if not isinstance(v, str):
            raise MessageError("schema", f"{what} must be a str")
        return v
    if code == "b":
        if not isinstance(v, bool):
            raise MessageError("schema", f"{what} must be a bool")
        return v
    if code in ("li", "lf"):
        if not isinstance(v, list):
            raise MessageError("schema", f"{what} must be a list")
        if code == "li":
            return [_check_int(x, what) for x in v]
        out = []
        for x in v:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise MessageError("schema", f"{what} must hold numbers")
            if not _finite(float(x)):
                raise MessageError("non_finite", f"{what} holds {x}")
            out.append(float(x))
        return out
    if code == "m":
        if not isinstance(v, dict) or not all(isinstance(k, str) for k in v):
            raise MessageError("schema", f"{what} must be a map with str keys")
        return v
    if code == "mi":
        if not isinstance(v, dict) or not all(isinstance(k, str) for k in v):
            raise MessageError("schema", f"{what} must be a map with str keys")
        return {k: _check_int(x, what) for k, x in v.items()}
    raise AssertionError(code)  # a typo in _SCHEMAS, not an input error


def _check_key(env: Envelope, key: str, run: str) -> None:
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != "swarm" or parts[1] != run:
        raise MessageError("key", f"key {key!r} is not under swarm/{run}")
    section, rest = parts[2], parts[3:]

    def same(a: int | str, b: str) -> bool:
        return str(a) == b

    if section in ("out", "in"):
        if len(rest) != 3 or env.kind not in AGENT_KINDS:
            raise MessageError("key", f"{env.kind!r} on {key!r}")
        a, b, rnd = rest
        src, dst = (a, b) if section == "out" else (b, a)
        if not (same(env.src, src) and same(env.dst, dst)):
            raise MessageError("key", f"src/dst {env.src}/{env.dst} do not match {key!r}")
        if AGENT_KINDS[env.kind] != rnd:
            raise MessageError("key", f"{env.kind!r} belongs to round {AGENT_KINDS[env.kind]!r}, key says {rnd!r}")
        if isinstance(env.src, str) or isinstance(env.dst, str):
            raise MessageError("schema", "agent messages need int src and dst")
    elif section == "metrics":
        if len(rest) != 1 or env.kind not in _METRIC_KINDS or not same(env.src, rest[0]):
            raise MessageError("key", f"{env.kind!r} from {env.src!r} on {key!r}")
    elif section == "control":
        if rest or env.kind != "control" or env.src != SUPERVISOR:
            raise MessageError("key", f"{env.kind!r} from {env.src!r} on {key!r}")
    elif section == "decision":
        p = env.payload
        if len(rest) != 3 or env.kind != "decision" or not is_proxy(str(env.src)):  # the proxy, or a host's shard of it
            raise MessageError("key", f"{env.kind!r} from {env.src!r} on {key!r}")
        if [str(p["src"]), str(p["dst"]), p["round"]] != rest:
            raise MessageError("key", f"decision payload does not match {key!r}")
    elif section == "state":
        if len(rest) != 1 or env.kind != "state" or not same(env.dst, rest[0]):
            raise MessageError("key", f"{env.kind!r} on {key!r}")
    elif section == "cmd":
        if len(rest) != 1 or env.kind != "cmd" or not same(env.src, rest[0]):
            raise MessageError("key", f"{env.kind!r} from {env.src!r} on {key!r}")
    elif section == "sim":
        if rest != ["state"] or env.kind != "state" or env.src != SIM:
            raise MessageError("key", f"{env.kind!r} from {env.src!r} on {key!r}")
    else:
        raise MessageError("key", f"unknown section {section!r} in {key!r}")


def peek_header(data: bytes, max_bytes: int = MAX_BYTES) -> dict[str, Any]:
    """The envelope's header fields (src, dst, it, seq, sent, kind) without validating its payload:
    what the recorder keeps of a message it already has (a proxy delivery of an `out` message).
    Raises MessageError when the bytes are no envelope at all."""
    if not isinstance(data, (bytes, bytearray, memoryview)) or len(data) > max_bytes:
        raise MessageError("malformed", "not an envelope of allowed size")
    try:
        raw = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False)
    except (ValueError, TypeError, msgpack.UnpackException, msgpack.ExtraData) as e:
        raise MessageError("malformed", f"not msgpack: {e}") from None
    if not isinstance(raw, dict) or not all(k in raw for k in ("src", "dst", "it", "seq", "sent", "kind")):
        raise MessageError("schema", "no envelope header")
    return {k: raw[k] for k in ("src", "dst", "it", "seq", "sent", "kind")}


def decode(data: bytes, *, run: str, key: str | None = None, shapes: Shapes | None = None, max_bytes: int = MAX_BYTES) -> Envelope:
    """Validate and decode one message; raises MessageError(reason) on anything untrusted.

    `key`, when given, is the Zenoh key the message arrived on: its src/dst/round must
    agree with the envelope. `shapes` pins the array shapes of agent messages.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MessageError("malformed", f"payload of type {type(data).__name__}")
    if len(data) > max_bytes:
        raise MessageError("too_large", f"{len(data)} bytes > {max_bytes}")
    try:
        raw = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False)
    except (ValueError, TypeError, msgpack.UnpackException, msgpack.ExtraData) as e:
        raise MessageError("malformed", f"not msgpack: {e}") from None
    if not isinstance(raw, dict):
        raise MessageError("malformed", "envelope is not a map")
    v = raw.get("v")
    if type(v) is not int or v != VERSION:  # not True, not 1.0: exactly the int this build reads
        raise MessageError("version", f"v={v!r}, this build reads v={VERSION}")
    if set(raw) != set(_HEADER):
        raise MessageError("schema", f"envelope keys {sorted(map(str, raw))}, expected {sorted(_HEADER)}")
    if not isinstance(raw["run"], str) or raw["run"] != run:
        raise MessageError("run", f"run {raw['run']!r}, expected {run!r}")
    kind = raw["kind"]
    if not isinstance(kind, str) or kind not in _SCHEMAS:
        raise MessageError("kind", f"unknown kind {kind!r}")
    for name in ("src", "dst"):
        v = raw[name]
        if isinstance(v, bool) or not isinstance(v, (int, str)) or (isinstance(v, int) and v < 0):
            raise MessageError("schema", f"{name}={v!r} must be a non-negative int or a str")
    it = _check_int(raw["it"], "it")
    seq = _check_int(raw["seq"], "seq")
    sent = _check_int(raw["sent"], "sent")
    if it < -1:
        raise MessageError("schema", f"it={it} < -1")
    payload = raw["payload"]
    if not isinstance(payload, dict):
        raise MessageError("schema", "payload is not a map")
    schema = _SCHEMAS[kind]
    unknown = set(payload) - set(schema)
    if unknown:
        raise MessageError("schema", f"{kind} has unknown fields {sorted(map(str, unknown))}")
    out: dict[str, Any] = {}
    for name, (code, required) in schema.items():
        if name not in payload:
            if required:
                raise MessageError("schema", f"{kind} lacks field {name!r}")
            continue
        out[name] = _decode_field(code, payload[name], kind, name, shapes)
    if kind in AGENT_KINDS and (it < 0 or isinstance(raw["src"], str) or isinstance(raw["dst"], str)):
        raise MessageError("schema", f"{kind} needs int src/dst and it >= 0")
    env = Envelope(VERSION, run, raw["src"], raw["dst"], it, seq, sent, kind, out)
    if key is not None:
        _check_key(env, key, run)
    return env
