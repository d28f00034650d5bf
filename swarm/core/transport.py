"""How a process reaches the run: endpoint and run-id checks, the Zenoh configs of the router and
its clients (explicit endpoints, multicast and gossip scouting off), loopback ports."""

from __future__ import annotations

import json
import re
import socket

import zenoh

from swarm.core.errors import ConfigError
from swarm.core.secure import Credentials, apply_client, load_credentials

__all__ = ["check_endpoint", "check_run_id", "router_config", "client_config", "undeclare_all", "free_loopback_port"]

_ENDPOINT = re.compile(r"^(?:tcp|tls)/([A-Za-z0-9.\-]+|\[[0-9a-fA-F:]+\]):(\d{1,5})$")
_RUN = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_endpoint(name: str, ep: str) -> str:
    m = _ENDPOINT.match(ep)
    if not m or not (1 <= int(m.group(2)) <= 65535):
        raise ConfigError(name, ep, "tcp/HOST:PORT (or tls/HOST:PORT on a secure run) with PORT in 1..65535")
    return ep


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
