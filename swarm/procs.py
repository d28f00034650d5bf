"""What every deployment process shares: Zenoh configs, the shutdown path, parent watching.

Each process (`agent/node.py`, `bridge/proxy.py`, `swarm/recorder`, `swarm/up.py`) opens
its session through `router_config` / `client_config` (explicit endpoints, multicast
scouting off) and installs `ShutdownFlag` so SIGINT / SIGTERM end its loop cleanly.
"""

from __future__ import annotations

import json
import os
import re
import signal
import threading

import zenoh

from swarm.errors import ConfigError

__all__ = ["router_config", "client_config", "ShutdownFlag", "check_endpoint", "check_run_id", "parent_alive"]

_ENDPOINT = re.compile(r"^tcp/([A-Za-z0-9.\-]+|\[[0-9a-fA-F:]+\]):(\d{1,5})$")
_RUN = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_endpoint(name: str, ep: str) -> str:
    m = _ENDPOINT.match(ep)
    if not m or not (1 <= int(m.group(2)) <= 65535):
        raise ConfigError(name, ep, "tcp/HOST:PORT with PORT in 1..65535")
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


def client_config(connect: str) -> zenoh.Config:
    """A client of the router at `connect`; never listens, never scouts."""
    conf = _base()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([check_endpoint("connect", connect)]))
    conf.insert_json5("listen/endpoints", "[]")
    return conf


class ShutdownFlag:
    """Set by SIGINT / SIGTERM (or by code); loops poll it or wait on it with a timeout."""

    def __init__(self, install: bool = True) -> None:
        self.event = threading.Event()
        self.signal: int | None = None
        if install and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._handle)
            signal.signal(signal.SIGTERM, self._handle)

    def _handle(self, signum, frame) -> None:  # noqa: ARG002 - signal handler signature
        self.signal = signum
        self.event.set()

    def set(self) -> None:
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float) -> bool:
        return self.event.wait(timeout)


def parent_alive(ppid: int | None) -> bool:
    """False once the process that spawned us is gone (we were re-parented): no orphans."""
    return ppid is None or os.getppid() == ppid
