"""Reads a recording back, message by message; a file cut short by a kill yields what it holds.

`open_recording` is the checked entry for the command line: it tells a file that is not MCAP
or that was cut short (no summary section) from a finished one, with a one-line error.
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Metadata
from mcap.stream_reader import StreamReader

from swarm.errors import RecordingError

__all__ = ["RecordedMessage", "Recording", "ChannelInfo", "open_recording", "iter_recording", "channel_counts", "summary_counts", "MAGIC"]

MAGIC = b"\x89MCAP0\r\n"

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


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    message_encoding: str
    schema: str  # schema name, "" for the schemaless msgpack channels
    fmt: str  # envelope | liveliness | viz
    count: int


class Recording:
    """A finished recording: its run, metadata, channels and messages (optionally cut in time)."""

    def __init__(self, path: Path, summary, metadata: dict[str, str]) -> None:
        self.path = Path(path)
        self._summary = summary
        self.metadata = metadata
        self.run = metadata.get("run", "")
        st = summary.statistics
        self.start_ns = st.message_start_time if st is not None else 0
        self.end_ns = st.message_end_time if st is not None else 0
        self.message_count = st.message_count if st is not None else 0
        counts = st.channel_message_counts if st is not None else {}
        self.channels = [
            ChannelInfo(ch.topic, ch.message_encoding, summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else "", ch.metadata.get("format", ""), counts.get(cid, 0))
            for cid, ch in sorted(summary.channels.items())
        ]
        self.chunks = len(summary.chunk_indexes)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9 if self.message_count else 0.0

    def messages(self, start_ns: int | None = None, end_ns: int | None = None, topics: list[str] | None = None) -> Iterator[RecordedMessage]:
        """Messages in log-time order, those with start_ns <= log_time < end_ns."""
        with open(self.path, "rb") as fh:
            r = make_reader(fh)
            try:
                for _schema, ch, msg in r.iter_messages(topics=topics, start_time=start_ns, end_time=end_ns, log_time_order=True):
                    yield RecordedMessage(ch.topic, msg.log_time, msg.publish_time, bytes(msg.data), ch.metadata.get("format", ""))
            except _TRUNCATED as e:
                raise RecordingError(f"{self.path}: damaged recording ({type(e).__name__}: {e}); try `swarm recover {self.path}`") from None


def read_metadata(path: Path) -> dict[str, str]:
    """The `run` metadata record, read from the front of the file (works on a cut file too)."""
    out: dict[str, str] = {}
    try:
        with open(path, "rb") as fh:
            for rec in StreamReader(fh).records:
                if isinstance(rec, Metadata) and rec.name == "run":
                    out = dict(rec.metadata)
                    break
    except _TRUNCATED:
        pass
    return out


def open_recording(path: Path) -> Recording:
    """A finished MCAP recording, or RecordingError naming what is wrong with the file."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(len(MAGIC))
        fh.seek(max(0, size - len(MAGIC)))
        tail = fh.read(len(MAGIC))
    if head != MAGIC:
        what = "an empty file" if size == 0 else f"starts with {head[:8]!r}"
        raise RecordingError(f"{path}: not an MCAP file ({what}; an MCAP file starts with {MAGIC!r})")
    if size < 2 * len(MAGIC) or tail != MAGIC:
        raise RecordingError(f"{path}: truncated MCAP ({size} bytes, no summary section: was its writer killed?); `swarm recover {path}` rebuilds it")
    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except _TRUNCATED as e:
        raise RecordingError(f"{path}: damaged MCAP summary ({e}); `swarm recover {path}` rebuilds it") from None
    if summary is None:
        raise RecordingError(f"{path}: MCAP without a summary section; `swarm recover {path}` rebuilds it")
    return Recording(path, summary, read_metadata(path))
