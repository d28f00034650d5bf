"""Reads a recording back, message by message; a file cut short by a kill yields what it holds."""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

__all__ = ["RecordedMessage", "iter_recording", "channel_counts", "summary_counts"]

# what the mcap reader raises on a file that ends mid-record
_TRUNCATED = (McapError, EOFError, ValueError, OSError, struct.error)


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    log_time: int
    publish_time: int
    data: bytes
    fmt: str


def iter_recording(path: Path) -> Iterator[RecordedMessage]:
    """Every message in file order. Stops quietly at a truncated tail (completed chunks survive)."""
    with open(path, "rb") as fh:
        reader = NonSeekingReader(fh)
        it = reader.iter_messages(log_time_order=False)
        while True:
            try:
                _schema, ch, msg = next(it)
            except StopIteration:
                return
            except _TRUNCATED:
                return
            yield RecordedMessage(ch.topic, msg.log_time, msg.publish_time, bytes(msg.data), ch.metadata.get("format", ""))


def channel_counts(path: Path) -> Counter[str]:
    """Messages per topic, counted by reading every record (works on unfinished files too)."""
    return Counter(m.topic for m in iter_recording(path))


def summary_counts(path: Path) -> Counter[str] | None:
    """Messages per topic from the summary section of a finished file; None if it has none."""
    try:
        with open(path, "rb") as fh:
            s = make_reader(fh).get_summary()
    except _TRUNCATED:
        return None
    if s is None or s.statistics is None:
        return None
    return Counter({s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()})
