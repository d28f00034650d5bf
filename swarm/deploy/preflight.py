"""What `swarm up` checks before it starts anything: the output folder can be written, `--gui` has a
display, the router's port is free (the default endpoint moves to the next free port), and a router
open beyond loopback without `--secure` is pointed out. A refusal is a `PreflightError`: one line,
exit 2, and nothing has been started or created."""

from __future__ import annotations

import errno
import os
import socket
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from swarm.core.errors import ConfigError, SwarmError
from swarm.core.secure import needs_tls
from swarm.core.transport import host_port

__all__ = ["DEFAULT_LISTEN", "PORT_SCAN", "Preflight", "PreflightError", "display_missing", "free_port_after", "port_problem", "preflight", "unwritable"]

from swarm.core.limits import DEFAULT_LISTEN  # noqa: E402 - where the CLI reads it, without this module
PORT_SCAN = 100  # ports tried after a taken default one


class PreflightError(ConfigError):
    """This machine cannot host the run as asked. A ConfigError, so the CLI says it in one line with
    exit 2; the message is the whole sentence, not `name=value is invalid`."""

    def __init__(self, name: str, value: object, detail: str) -> None:
        SwarmError.__init__(self, detail)
        self.name, self.value, self.allowed = name, value, detail


@dataclass(frozen=True)
class Preflight:
    listen: str  # the endpoint the router is to listen on (the default one may have moved)
    notes: tuple[str, ...] = ()  # lines to show before the run starts: a moved port, a warning


def port_problem(host: str, port: int) -> str | None:
    """Why a router could not listen on host:port (None: it could). The probe binds as the router
    does, with SO_REUSEADDR, so a port whose last connection is in TIME_WAIT counts as free."""
    try:
        family, kind, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror:
        return f"{host} does not resolve to an address"
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
            s.listen(1)
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                return f"port {port} on {host} is in use (another swarm up, or another program)"
            if e.errno == errno.EADDRNOTAVAIL:
                return f"{host} is not an address of this machine"
            if e.errno == errno.EACCES:
                return f"listening on port {port} is not allowed (ports below 1024 need privileges)"
            return f"cannot listen on {host}:{port} ({e.strerror})"
    return None


def free_port_after(host: str, port: int, scan: int = PORT_SCAN) -> int | None:
    """The first port after `port` (at most `scan` on) that a router could listen on."""
    for p in range(port + 1, min(port + scan, 65535) + 1):
        if port_problem(host, p) is None:
            return p
    return None


def display_missing(env: Mapping[str, str], platform: str) -> str | None:
    """Why a window cannot open here (None: it can, as far as one can tell before trying)."""
    if not platform.startswith("linux") or env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"):
        return None
    return "DISPLAY and WAYLAND_DISPLAY are not set"


def unwritable(out: Path) -> str | None:
    """Why `out` cannot become the run's output folder (None: it can). Nothing is left behind: the
    probe is a temporary file in `out`, or in its nearest existing parent when `out` does not exist."""
    p = Path(out).absolute()
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is a file, not a folder" if probe != p else f"{out} is a file, not a folder"
    try:
        fd, name = tempfile.mkstemp(prefix=".swarm-preflight-", dir=probe)
    except OSError as e:
        return f"cannot write in {probe} ({e.strerror or e})"
    os.close(fd)
    os.unlink(name)
    return None


def preflight(listen: str | None, out: Path, gui: bool = False, secure: bool = False,
              env: Mapping[str, str] | None = None, platform: str | None = None, default: str = DEFAULT_LISTEN) -> Preflight:
    """The checks, cheapest first. `listen` None: the `default` endpoint, moved to the next free port
    when it is taken; an explicit endpoint that cannot be listened on is refused."""
    env = os.environ if env is None else env
    platform = sys.platform if platform is None else platform
    if (why := unwritable(out)) is not None:
        raise PreflightError("--out", str(out), f"--out {out}: the output folder cannot be created or written: {why}")
    if gui and (why := display_missing(env, platform)) is not None:
        raise PreflightError("--gui", True, f"--gui needs a display, but {why}; on a headless machine --render out.gif draws the run instead")
    endpoint = default if listen is None else listen
    host, port = host_port(endpoint)
    notes: list[str] = []
    if (why := port_problem(host, port)) is not None:
        if listen is not None:
            nxt = free_port_after(host, port) if "in use" in why else None
            hint = f"; choose a free port, e.g. --listen {_with_port(endpoint, nxt)}" if nxt is not None else ""
            raise PreflightError("--listen", listen, f"--listen {listen}: the router cannot listen there: {why}{hint}")
        nxt = free_port_after(host, port)
        if nxt is None:
            raise PreflightError("--listen", endpoint, f"the default router endpoint {endpoint} is taken ({why}) and so are the next {PORT_SCAN} ports; choose one with --listen tcp/HOST:PORT")
        endpoint = _with_port(endpoint, nxt)
        notes.append(f"note: {why}; the router listens on {endpoint} instead")
    if needs_tls(endpoint) and not secure:
        notes.append(f"warning: --listen {endpoint} opens the router beyond this machine without authentication: anyone who reaches it can read the run "
                     "(what they publish fails the run's seal and is dropped); add --secure for user/password, a per-process ACL and TLS")
    return Preflight(endpoint, tuple(notes))


def _with_port(endpoint: str, port: int) -> str:
    return f"{endpoint.rsplit(':', 1)[0]}:{port}"
