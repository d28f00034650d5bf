"""Re-publishes a recording's raw messages on Zenoh, on their original keys, at recorded timing / speed."""

from __future__ import annotations

import time
from dataclasses import dataclass

import zenoh

from swarm.core.errors import ConfigError
from swarm.core.lifecycle import ShutdownFlag
from swarm.core.transport import client_config
from swarm.recorder.reader import Recording

__all__ = ["RepublishResult", "republish"]


@dataclass(frozen=True)
class RepublishResult:
    published: int
    skipped: int  # liveliness events and visualisation channels: not Zenoh puts of the run
    wall_s: float
    recorded_s: float


def republish(rec: Recording, connect: str, speed: float = 1.0, start_ns: int | None = None, end_ns: int | None = None, stop: ShutdownFlag | None = None, progress=None) -> RepublishResult:
    """Puts every envelope in [start_ns, end_ns) at t0 + (log_time - first) / speed; `stop` ends it early.
    `progress(messages read, messages in the file)` (the total from the summary; a window ends early)."""
    if not speed > 0:
        raise ConfigError("--speed", speed, "> 0 (1 = recorded timing, 10 = ten times faster)")
    stop = stop or ShutdownFlag(install=False)
    published = skipped = 0
    first = None
    t_wall0 = time.monotonic()
    last = 0
    with zenoh.open(client_config(connect)) as session:
        pubs: dict[str, zenoh.Publisher] = {}
        total = rec.message_count
        for k, m in enumerate(rec.messages(start_ns, end_ns)):
            if progress is not None and k % 100 == 0:
                progress(k, total)
            if m.fmt != "envelope":
                skipped += 1
                continue
            if first is None:
                first = m.log_time
                t_wall0 = time.monotonic()
            due = t_wall0 + (m.log_time - first) / 1e9 / speed
            while (left := due - time.monotonic()) > 0:
                if stop.wait(min(left, 0.2)):
                    break
            if stop.is_set():
                break
            p = pubs.get(m.topic)
            if p is None:
                p = pubs[m.topic] = session.declare_publisher(m.topic, congestion_control=zenoh.CongestionControl.BLOCK)
            p.put(m.data)
            published += 1
            last = m.log_time
        for p in pubs.values():
            p.undeclare()
    return RepublishResult(published, skipped, time.monotonic() - t_wall0, ((last - first) / 1e9) if first is not None else 0.0)
