"""`swarm replay FILE --foxglove`: a recording's visualisation channels served over the Foxglove
WebSocket protocol, message by message at their log times scaled by the speed.

The playback starts when the first client subscribes (a viewer opened later would miss the
start; a client that subscribes to the scene later still gets the whole scene, see
`swarm.recorder.viewer`), and once it is over the server stays up until every client has closed,
so the last picture stays on screen. It also ends when every client has been gone for
`CLIENTS_GONE_S` (a viewer that resubscribes while it changes its layout is not gone). Ctrl-C
ends it at any point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from swarm.core.errors import ConfigError, RecordingError
from swarm.core.lifecycle import ShutdownFlag
from swarm.recorder.reader import Recording
from swarm.recorder.scene import VizMessage
from swarm.recorder.viewer import VizServer

__all__ = ["CLIENTS_GONE_S", "ServeResult", "serve_recording"]

CLIENTS_GONE_S = 2.0


@dataclass(frozen=True)
class ServeResult:
    url: str
    served: int  # messages sent to the server
    wall_s: float  # from the first message to the last
    recorded_s: float  # the log-time span they cover
    complete: bool  # the whole window was played (not cut short by Ctrl-C)


def serve_recording(rec: Recording, host: str, port: int, speed: float = 1.0, start_ns: int | None = None, end_ns: int | None = None,
                    stop: ShutdownFlag | None = None, say=print, progress=None) -> ServeResult:
    """Serves the /viz channels of `rec` in [start_ns, end_ns) on host:port. `say(line)` tells the
    user where to connect; `progress(messages served, messages)`."""
    if not speed > 0:
        raise ConfigError("--speed", speed, "> 0 (1 = recorded timing, 10 = ten times faster)")
    channels = {c.topic: c for c in rec.viz_channels()}
    if not channels:
        raise RecordingError(f"{rec.path}: no visualisation channels to serve (recorded with --no-viz?)")
    stop = stop or ShutdownFlag(install=False)
    server = VizServer(host, port, name=f"swarm replay {rec.run}", channels=channels.values())
    served, first, last, t_wall0, complete = 0, None, 0, time.monotonic(), False
    try:
        say(f"serving {len(channels)} /viz channels of {rec.path} on {server.url} (Foxglove: Open connection -> {server.url}); "
            "the replay starts when a client subscribes; Ctrl-C ends it")
        while not server.first_subscription.is_set():
            if stop.wait(0.1):
                return ServeResult(server.url, 0, 0.0, 0.0, False)
        topics = list(channels)
        total = rec.topic_count(topics)
        for m in rec.messages(start_ns, end_ns, topics=topics):
            if first is None:
                first, t_wall0 = m.log_time, time.monotonic()
            due = t_wall0 + (m.log_time - first) / 1e9 / speed
            while (left := due - time.monotonic()) > 0:
                if stop.wait(min(left, 0.2)) or server.idle_s() > CLIENTS_GONE_S:
                    break
            if stop.is_set() or server.idle_s() > CLIENTS_GONE_S:
                break
            c = channels[m.topic]
            server.log(VizMessage(m.topic, c.encoding, c.schema_name, c.schema_encoding, c.schema_data, m.data, m.log_time))
            served += 1
            last = m.log_time
            if progress is not None and served % 50 == 0:
                progress(served, total)
        else:
            complete = True
        wall = time.monotonic() - t_wall0
        if complete:
            say(f"replay over ({served} messages); serving until every client has closed (Ctrl-C ends)")
            while not server.clients_gone.is_set() and not stop.wait(0.1):
                server.tick()
        return ServeResult(server.url, served, wall, (last - first) / 1e9 if first is not None else 0.0, complete and not stop.is_set())
    finally:
        server.stop()
