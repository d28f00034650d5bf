"""The live view: the visualisation channels served over the Foxglove WebSocket protocol.

`VizServer` wraps the Foxglove SDK's server (`foxglove.start_server`, one `foxglove.Context` per
server, so nothing else in the process logs to it). It is given the already-encoded messages the
scene builder makes (`swarm.recorder.scene.VizMessage`: protobuf `foxglove.SceneUpdate`, JSON
plot messages) and logs them unchanged on one channel per topic, with their log time. The
recorder serves a run live with it (`swarm up --foxglove`); `swarm replay --foxglove` serves a
recording's channels.

The scene channel re-sends only the entities that changed, so a client that subscribes late would
miss the goals, the scenery and every robot that stands still: the server keeps the latest
version of every entity and, after a new subscription to the scene, sends them all once (from the
thread that logs, never from the SDK's callback thread).
"""

from __future__ import annotations

import errno
import socket
import threading
import time
from collections.abc import Iterable

import foxglove
from foxglove import Channel, Context, Schema
from foxglove.websocket import ServerListener
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from swarm.core.errors import ConfigError
from swarm.recorder.channels import VizChannel
from swarm.recorder.scene import SCENE_CHANNEL, SCENE_TOPIC, VizMessage

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "SUBPROTOCOL", "VizServer", "check_serve"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
SUBPROTOCOL = "foxglove.sdk.v1"  # what the SDK's server (0.30) negotiates


def check_serve(host: str, port: int, port_name: str = "--foxglove-port", host_name: str = "--foxglove-host") -> None:
    """ConfigError unless a server can listen on host:port now (a port in 1..65535, free, on an
    address of this machine); checked before anything starts."""
    if not isinstance(port, int) or not 1 <= port <= 65535:
        raise ConfigError(port_name, port, "a TCP port in 1..65535")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError):
        raise ConfigError(host_name, host, "an address or host name of this machine (e.g. 127.0.0.1, or 0.0.0.0 for every interface)") from None
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a port in TIME_WAIT is free for a listener
        try:
            s.bind(addr)
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise ConfigError(port_name, port, f"a free port on {host} ({port} is in use)") from None
            if e.errno == errno.EACCES:
                raise ConfigError(port_name, port, f"a port this user may listen on ({port} needs privileges)") from None
            raise ConfigError(host_name, host, f"an address of this machine ({e.strerror})") from None


class _Listener(ServerListener):
    """The SDK's callbacks (on its own threads): they only set flags and count subscriptions."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.subscriptions: set[tuple[int, int]] = set()  # (client id, channel id)
        self.scene_subscribed = threading.Event()  # a new subscription to the scene: send it whole
        self.first = threading.Event()  # someone subscribed to something, ever
        self.all_gone = threading.Event()  # every subscription that was made has ended
        self.gone_at = 0.0  # monotonic time it happened

    def on_subscribe(self, client, channel) -> None:
        with self.lock:
            self.subscriptions.add((client.id, channel.id))
            self.all_gone.clear()
        if channel.topic == SCENE_TOPIC:
            self.scene_subscribed.set()
        self.first.set()

    def on_unsubscribe(self, client, channel) -> None:
        with self.lock:
            self.subscriptions.discard((client.id, channel.id))
            if not self.subscriptions:
                self.gone_at = time.monotonic()
                self.all_gone.set()


class VizServer:
    """A Foxglove WebSocket server for visualisation messages; `stop()` is idempotent."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, name: str = "swarm", channels: Iterable[VizChannel] = (SCENE_CHANNEL,)) -> None:
        self.host = host
        self._ctx = Context()
        self._listener = _Listener()
        # raises RuntimeError (FoxgloveError) when the port is taken
        self._server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx, server_listener=self._listener)
        self.port = self._server.port
        self._channels: dict[str, Channel] = {}
        self._entities: dict[str, object] = {}  # entity id -> its latest SceneEntity
        self._last_scene_ns = 0
        self.logged = 0
        self._stopped = False
        for c in channels:
            self.channel(c)  # advertised from the start, so a client sees them when it connects

    @property
    def url(self) -> str:
        host = "localhost" if self.host in ("127.0.0.1", "::1", "localhost") else self.host
        return f"ws://{host}:{self.port}"

    @property
    def first_subscription(self) -> threading.Event:
        return self._listener.first

    @property
    def clients_gone(self) -> threading.Event:
        """Set while every subscription made so far has ended (the clients closed)."""
        return self._listener.all_gone

    def idle_s(self) -> float:
        """Seconds since the last subscription ended (0 while a client is subscribed, or before any was)."""
        with self._listener.lock:
            return time.monotonic() - self._listener.gone_at if self._listener.all_gone.is_set() else 0.0

    def channel(self, c: VizChannel) -> Channel:
        ch = self._channels.get(c.topic)
        if ch is None:
            schema = Schema(name=c.schema_name, encoding=c.schema_encoding, data=c.schema_data)
            ch = self._channels[c.topic] = Channel(c.topic, message_encoding=c.encoding, schema=schema, context=self._ctx)
        return ch

    def log(self, v: VizMessage) -> None:
        if self._stopped:
            return
        self.tick()
        self.channel(v.channel).log(v.data, log_time=v.log_time)
        self.logged += 1
        if v.topic == SCENE_TOPIC:
            self._merge(v.data, v.log_time)

    def tick(self) -> None:
        """Send the whole scene if a client subscribed to it since the last call."""
        if self._listener.scene_subscribed.is_set() and not self._stopped:
            self._listener.scene_subscribed.clear()
            if self._entities:
                data = SceneUpdate(entities=list(self._entities.values())).SerializeToString()
                self.channel(SCENE_CHANNEL).log(data, log_time=self._last_scene_ns)

    def _merge(self, data: bytes, t: int) -> None:
        upd = SceneUpdate.FromString(data)
        for d in upd.deletions:
            if d.type == d.ALL:
                self._entities.clear()
            else:
                self._entities.pop(d.id, None)
        for e in upd.entities:
            self._entities[e.id] = e
        self._last_scene_ns = t

    def stop(self) -> None:
        if not self._stopped:
            self._stopped = True
            self._server.stop()
