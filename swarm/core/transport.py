"""How a process reaches the run: endpoint and run-id checks, the Zenoh configs of the router and
its clients (explicit endpoints, multicast and gossip scouting off), loopback ports, and the
`Bus` a node talks through: Zenoh, or an in-memory loopback for tests."""

from __future__ import annotations

import json
import re
import socket
import threading
from collections.abc import Callable
from typing import Protocol

import zenoh

from swarm.core.errors import ConfigError, MessageError
from swarm.core.seal import RunKey
from swarm.core.secure import Credentials, apply_client, load_credentials
from swarm.core.wire import MAX_BYTES

__all__ = [
    "Bus",
    "LoopbackBus",
    "LoopbackHub",
    "ZenohBus",
    "check_endpoint",
    "check_run_id",
    "client_config",
    "free_loopback_port",
    "key_matches",
    "opened",
    "router_config",
    "seal_of",
    "undeclare_all",
]

_ENDPOINT = re.compile(r"^(?:tcp|tls)/([A-Za-z0-9.\-]+|\[[0-9a-fA-F:]+\]):(\d{1,5})$")
_RUN = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_endpoint(name: str, ep: str) -> str:
    m = _ENDPOINT.match(ep)
    if not m or not (1 <= int(m.group(2)) <= 65535):
        raise ConfigError(name, ep, "tcp/HOST:PORT (or tls/HOST:PORT on a secure run) with PORT in 1..65535")
    return ep


def host_port(ep: str) -> tuple[str, int]:
    """(HOST, PORT) of a valid tcp/HOST:PORT or tls/HOST:PORT endpoint (brackets of an IPv6 host dropped)."""
    m = _ENDPOINT.match(check_endpoint("endpoint", ep))
    return m.group(1).strip("[]"), int(m.group(2))


def check_run_id(run: str) -> str:
    if not _RUN.match(run):
        raise ConfigError("run", run, "1-64 characters from [A-Za-z0-9_-] (it is a key-expression chunk)")
    return run


def _base() -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


def router_config(listen: str) -> zenoh.Config:
    """The embedded router of `swarm up`: listens on one explicit endpoint."""
    conf = _base()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([check_endpoint("listen", listen)]))
    return conf


def client_config(connect: str, credentials=None, run: str | None = None) -> zenoh.Config:
    """A client of the router at `connect`; never listens, never scouts. `credentials` (a path
    or loaded Credentials) joins a `swarm up --secure` run."""
    conf = _base()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([check_endpoint("connect", connect)]))
    conf.insert_json5("listen/endpoints", "[]")
    creds = credentials if credentials is None or isinstance(credentials, Credentials) else load_credentials(credentials)
    apply_client(conf, connect, creds, run)
    return conf


def undeclare_all(*groups) -> None:
    """Undeclare every zenoh entity (subscriber, publisher, token) in the groups; None is skipped."""
    for g in groups:
        for e in g:
            if e is not None:
                e.undeclare()


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that the OS reports free now, for a router to listen on a moment
    later (another process could take it in between only by binding that very port)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- sealed messages (swarm/core/seal.py) ----------------------------------------------------------


def seal_of(seal: RunKey | None, key: str, data: bytes) -> bytes | None:
    """The attachment that seals `data` on `key` (None on an unsealed run)."""
    return seal.tag(key, data) if seal is not None else None


def opened(seal: RunKey | None, sample: zenoh.Sample) -> tuple[str, bytes]:
    """(key, bytes) of a sample whose seal holds; MessageError("unsigned" / "forged") otherwise. On
    an unsealed run (no key) every sample opens."""
    key, data = str(sample.key_expr), sample.payload.to_bytes()
    if len(data) > MAX_BYTES:  # before the seal is computed over it: no receiver hashes 8 MB for a stranger
        raise MessageError("too_large", f"{len(data)} bytes > {MAX_BYTES}")
    if seal is not None:
        att = sample.attachment
        seal.check(key, data, att.to_bytes() if att is not None else None)
    return key, data


# ---- the bus: what a node needs of the transport ---------------------------------------------------


class Bus(Protocol):
    """Publish and subscribe on key expressions, and liveliness tokens for the roster. Callbacks
    run on the transport's threads: they must only decode and enqueue."""

    def put(self, key: str, data: bytes) -> None: ...

    def subscribe(self, pattern: str, callback: Callable[[str, bytes], None]) -> None: ...

    def roster(self, pattern: str, callback: Callable[[str, bool], None], history: bool = False) -> None:
        """`callback(key, alive)` when a token matching `pattern` appears or goes."""
        ...

    def token(self, key: str) -> None: ...

    def close(self) -> None:
        """Undeclare everything this bus declared (its tokens go: the roster sees it leave)."""
        ...


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh's key-expression match for the patterns the project uses: `*` is one chunk, `**` any."""

    def match(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (p[0] == "*" or p[0] == k[0]) and match(p[1:], k[1:])

    return match(pattern.split("/"), key.split("/"))


class ZenohBus:
    """The Bus over a zenoh.Session (which the caller opens and closes): publishers per key with
    congestion control BLOCK (Zenoh's DROP would lose messages silently under bursts). With the
    run's key every put is sealed and a sample whose seal fails goes to `reject(key, error)`, not
    to the subscriber. `sealed_seen`: a sealed message reached a bus that has no key (a joiner that was
    not given the run's key)."""

    def __init__(self, session: zenoh.Session, seal: RunKey | None = None, reject: Callable[[str, MessageError], None] | None = None) -> None:
        self.session, self.seal = session, seal
        self.reject = reject or (lambda key, err: None)
        self.sealed_seen = False
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._declared: list = []

    def put(self, key: str, data: bytes) -> None:
        p = self._pubs.get(key)
        if p is None:
            p = self._pubs[key] = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        p.put(data, attachment=seal_of(self.seal, key, data))

    def subscribe(self, pattern: str, callback: Callable[[str, bytes], None]) -> None:
        def on(sample: zenoh.Sample) -> None:
            if self.seal is None and sample.attachment is not None:
                self.sealed_seen = True
            try:
                key, data = opened(self.seal, sample)
            except MessageError as e:
                self.reject(str(sample.key_expr), e)
                return
            callback(key, data)

        self._declared.append(self.session.declare_subscriber(pattern, on))

    def roster(self, pattern: str, callback: Callable[[str, bool], None], history: bool = False) -> None:
        cb = lambda s: callback(str(s.key_expr), s.kind == zenoh.SampleKind.PUT)
        self._declared.append(self.session.liveliness().declare_subscriber(pattern, cb, history=history))

    def token(self, key: str) -> None:
        self._declared.append(self.session.liveliness().declare_token(key))

    def close(self) -> None:
        undeclare_all(reversed(self._declared), self._pubs.values())
        self._declared.clear()
        self._pubs.clear()


class LoopbackHub:
    """An in-memory router for LoopbackBus endpoints: every put reaches, at once and on the
    caller's thread, every matching subscriber of every endpoint (tests, examples, one process)."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.endpoints: list[LoopbackBus] = []
        self.log: list[tuple[str, bytes]] = []

    def bus(self) -> LoopbackBus:
        b = LoopbackBus(self)
        with self.lock:
            self.endpoints.append(b)
        return b

    def _tokens(self) -> list[str]:
        return [k for b in self.endpoints for k in b._tokens]

    def _put(self, key: str, data: bytes) -> None:
        with self.lock:
            self.log.append((key, data))
            subs = [cb for b in self.endpoints for p, cb in b._subs if key_matches(p, key)]
        for cb in subs:
            cb(key, data)

    def _liveliness(self, key: str, alive: bool) -> None:
        with self.lock:
            subs = [cb for b in self.endpoints for p, cb in b._rosters if key_matches(p, key)]
        for cb in subs:
            cb(key, alive)


class LoopbackBus:
    def __init__(self, hub: LoopbackHub) -> None:
        self.hub = hub
        self._subs: list[tuple[str, Callable]] = []
        self._rosters: list[tuple[str, Callable]] = []
        self._tokens: list[str] = []

    def put(self, key: str, data: bytes) -> None:
        self.hub._put(key, data)

    def subscribe(self, pattern: str, callback: Callable[[str, bytes], None]) -> None:
        with self.hub.lock:
            self._subs.append((pattern, callback))

    def roster(self, pattern: str, callback: Callable[[str, bool], None], history: bool = False) -> None:
        with self.hub.lock:
            self._rosters.append((pattern, callback))
            present = [k for k in self.hub._tokens() if key_matches(pattern, k)] if history else []
        for k in present:
            callback(k, True)

    def token(self, key: str) -> None:
        with self.hub.lock:
            self._tokens.append(key)
        self.hub._liveliness(key, True)

    def close(self) -> None:
        with self.hub.lock:
            gone, self._tokens = self._tokens, []
            self._subs.clear()
            self._rosters.clear()
        for k in gone:
            self.hub._liveliness(k, False)
