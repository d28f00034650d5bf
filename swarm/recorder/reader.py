"""Reads a recording back, message by message; a file cut short by a kill yields what it holds.

`open_recording` is the checked entry for the command line: it tells a file that is not MCAP
or that was cut short (no summary section) from a finished one, with a one-line error.
"""

from __future__ import annotations

import hashlib
import heapq
import struct
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import msgpack
import zstandard
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Metadata
from mcap.stream_reader import StreamReader

from swarm.core.errors import MessageError, RecordingError
from swarm.core.keys import parse_key
from swarm.core.wire import peek_header
from swarm.recorder.channels import VizChannel
from swarm.recorder.modes import KINDS_METADATA, NOT_KEPT_METADATA, Contents

__all__ = ["ARRIVAL", "MAGIC", "READ_ERRORS", "Arrival", "ChannelInfo", "RecordedMessage", "Recording", "arrival", "channel_counts", "delivery_ref", "is_finished", "iter_recording", "metadata_records", "mirror_out_topic", "network_messages", "not_finished", "not_kept_counts", "open_recording", "recording_counts", "recording_parts", "summary_counts"]

MAGIC = b"\x89MCAP0\r\n"

# what the mcap reader raises on a file that ends mid-record, or on a chunk whose bytes were
# damaged (its CRC: McapError; its zstd stream, the compression every recorder writes: ZstdError)
READ_ERRORS = (McapError, EOFError, ValueError, OSError, struct.error, zstandard.ZstdError)


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    log_time: int
    publish_time: int
    data: bytes
    fmt: str
    encoding: str = ""  # the channel's message encoding (msgpack, protobuf, json), where the reader says
    schema: str = ""  # the channel's schema name ("" for the schemaless msgpack channels)


ARRIVAL = "arrival"  # the format of an `in` channel: when a delivery arrived, not its payload again


def delivery_ref(out_topic: str, data: bytes) -> bytes:
    """The reference an `in` arrival record holds to the `out` record with these bytes."""
    return hashlib.blake2b(out_topic.encode() + b"\0" + data, digest_size=8).digest()


def mirror_out_topic(in_topic: str) -> str | None:
    """`swarm/<run>/out/<src>/<dst>/<round>` for `swarm/<run>/in/<dst>/<src>/<round>` (None otherwise)."""
    parts = in_topic.split("/")
    if len(parts) != 6 or parts[0] != "swarm" or parts[2] != "in":
        return None
    return "/".join(["swarm", parts[1], "out", parts[4], parts[3], parts[5]])


@dataclass(frozen=True)
class Arrival:
    """A proxy delivery as recorded: the `out` message of (src, dst, round) with this seq and
    iteration arrived at `log_time`; its payload is the `out` record's whose `delivery_ref` is `ref`."""

    src: int
    dst: int
    round: str
    it: int
    seq: int
    sent: int
    log_time: int
    ref: bytes = b""


def arrival(m: RecordedMessage) -> Arrival | None:
    """The Arrival an `in` record stands for (None for any other record, or a malformed one).

    A delivery is recorded as an arrival header, or in full when the recorder saw it before its
    `out` message (under load the router may hand the two over in either order): both are
    arrivals; the full one's `ref` is computed from its bytes."""

    k = parse_key(m.topic)
    if m.fmt not in (ARRIVAL, "envelope") or k is None or k.section != "in" or k.link is None:
        return None
    try:
        src, dst, rnd = k.link
        if m.fmt == ARRIVAL:
            h = msgpack.unpackb(m.data, raw=False)
            ref = bytes(h.get("ref", b""))
        else:
            h = peek_header(m.data)
            ref = delivery_ref(mirror_out_topic(m.topic) or "", m.data)
        return Arrival(src, dst, rnd, int(h["it"]), int(h["seq"]), int(h["sent"]), m.log_time, ref)
    except (ValueError, TypeError, KeyError, MessageError, msgpack.UnpackException):
        return None


class _Position:
    """A read-only file wrapper that reports how far a reader got (`progress(bytes read, size)`)."""

    def __init__(self, fh, size: int, progress) -> None:
        self.fh, self.size, self.progress, self.pos = fh, size, progress, 0

    def read(self, n: int = -1) -> bytes:
        b = self.fh.read(n)
        self.pos += len(b)
        self.progress(self.pos, self.size)
        return b

    def readable(self) -> bool:
        return True


def iter_recording(path: Path, progress=None) -> Iterator[RecordedMessage]:
    """Every message in file order. Stops quietly at a truncated tail (completed chunks survive).
    `progress(bytes read, file size)` is called as the file is read."""
    with open(path, "rb") as raw:
        fh = raw if progress is None else _Position(raw, Path(path).stat().st_size, progress)
        reader = NonSeekingReader(fh)
        it = reader.iter_messages(log_time_order=False)
        while True:
            try:
                schema, ch, msg = next(it)
            except StopIteration:
                return
            except READ_ERRORS:
                return
            yield RecordedMessage(ch.topic, msg.log_time, msg.publish_time, bytes(msg.data), ch.metadata.get("format", ""), ch.message_encoding, schema.name if schema is not None else "")


def network_messages(path: Path) -> Iterator[tuple[str, bytes]]:
    """(topic, payload) of every recorded swarm message as it was on the network: an `in`
    arrival record resolved to the bytes of the `out` record it refers to (none is lost if
    its `out` is in the file; an unresolved one is skipped)."""
    by_ref: dict[bytes, bytes] = {}
    pending: list[tuple[str, bytes]] = []
    for m in iter_recording(path):
        if m.fmt == "envelope":
            if m.topic.split("/")[2:3] == ["out"]:
                by_ref[delivery_ref(m.topic, m.data)] = m.data
            yield m.topic, m.data
        elif m.fmt == ARRIVAL and (a := arrival(m)) is not None:
            pending.append((m.topic, a.ref))
    for topic, ref in pending:
        if ref in by_ref:
            yield topic, by_ref[ref]


def channel_counts(path: Path) -> Counter[str]:
    """Messages per topic, counted by reading every record (works on unfinished files too)."""
    return Counter(m.topic for m in iter_recording(path))


def summary_counts(path: Path) -> Counter[str] | None:
    """Messages per topic from the summary section of a finished file; None if it has none."""
    try:
        with open(path, "rb") as fh:
            s = make_reader(fh).get_summary()
    except READ_ERRORS:
        return None
    if s is None or s.statistics is None:
        return None
    return Counter({s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()})


def metadata_records(path: Path) -> dict[str, dict[str, str]]:
    """The metadata records of a finished file by name (the last of each), read through its
    summary's metadata index; {} for a file without a summary section."""
    out: dict[str, dict[str, str]] = {}
    try:
        if not is_finished(path):
            return out
        with open(path, "rb") as fh:
            for m in make_reader(fh).iter_metadata():
                out[m.name] = dict(m.metadata)
    except READ_ERRORS:
        return {}
    return out


def not_kept_counts(path: Path) -> Counter[str]:
    """Raw messages per topic the recorder saw and did not keep (a `--record viz` file), over the
    file and its continuation files; empty for a file that kept everything."""
    total: Counter[str] = Counter()
    for p in recording_parts(path):
        rec = metadata_records(p).get(NOT_KEPT_METADATA)
        total.update((Contents.parse(rec, "counts") if rec is not None else None) or {})
    return total


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    message_encoding: str
    schema: str  # schema name, "" for the schemaless msgpack channels
    fmt: str  # envelope | liveliness | viz
    count: int


class Recording:
    """A finished recording: its run, metadata, channels and messages (optionally cut in time).

    A run whose recorder was restarted has continuation files beside run.mcap (run.1.mcap, ...):
    they are read with it, in order, as one recording (channels merged by topic, counts summed,
    messages merged in log-time order)."""

    def __init__(self, path: Path, summary, metadata: dict[str, str], more: list[tuple[Path, object]] = ()) -> None:
        self.path = Path(path)
        self.parts = [self.path, *(Path(p) for p, _ in more)]
        self.metadata = metadata
        self.run = metadata.get("run", "")
        self.record = metadata.get("record", "all")  # what the recorder kept (swarm.recorder.modes)
        summaries = self.summaries = [summary, *(s for _, s in more)]
        stats = [s.statistics for s in summaries if s.statistics is not None and s.statistics.message_count]
        self.start_ns = min((st.message_start_time for st in stats), default=0)
        self.end_ns = max((st.message_end_time for st in stats), default=0)
        self.message_count = sum(st.message_count for st in stats)
        merged: dict[str, ChannelInfo] = {}
        for s in summaries:
            counts = s.statistics.channel_message_counts if s.statistics is not None else {}
            for cid, ch in sorted(s.channels.items()):
                c = ChannelInfo(ch.topic, ch.message_encoding, s.schemas[ch.schema_id].name if ch.schema_id in s.schemas else "", ch.metadata.get("format", ""), counts.get(cid, 0))
                old = merged.get(c.topic)
                merged[c.topic] = c if old is None else ChannelInfo(old.topic, old.message_encoding, old.schema, old.fmt, old.count + c.count)
        self.channels = list(merged.values())
        self.chunks = sum(len(s.chunk_indexes) for s in summaries)

    @property
    def bytes(self) -> int:
        return sum(p.stat().st_size for p in self.parts)

    def raw_counts(self) -> Counter[str]:
        """Raw messages per topic (swarm/...) that reached the recorder: the file's channels plus
        what a `--record viz` recorder saw and left out."""
        c = Counter({ch.topic: ch.count for ch in self.channels if ch.topic.startswith("swarm/")})
        c.update(not_kept_counts(self.path))
        return c

    def kinds(self) -> Counter[str] | None:
        """The kinds of the envelopes the recorder kept, from its metadata (None if a part lacks it:
        an older recording, or one whose recorder was killed)."""
        total: Counter[str] = Counter()
        for p in self.parts:
            rec = metadata_records(p).get(KINDS_METADATA)
            k = Contents.parse(rec, "kinds") if rec is not None else None
            if k is None:
                return None
            total.update(k)
        return total

    def viz_channels(self) -> list[VizChannel]:
        """The visualisation channels with their schemas, by topic."""
        out: dict[str, VizChannel] = {}
        for s in self.summaries:
            for _, ch in sorted(s.channels.items()):
                if ch.metadata.get("format") == "viz" and ch.topic not in out and ch.schema_id in s.schemas:
                    sc = s.schemas[ch.schema_id]
                    out[ch.topic] = VizChannel(ch.topic, ch.message_encoding, sc.name, sc.encoding, bytes(sc.data))
        return list(out.values())

    def topic_count(self, topics: list[str] | None = None) -> int:
        """Messages on these topics (all when None), from the summary."""
        return sum(c.count for c in self.channels if topics is None or c.topic in topics)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9 if self.message_count else 0.0

    def _part_messages(self, path: Path, start_ns, end_ns, topics, reverse: bool = False) -> Iterator[RecordedMessage]:
        with open(path, "rb") as fh:
            r = make_reader(fh)
            try:
                for _schema, ch, msg in r.iter_messages(topics=topics, start_time=start_ns, end_time=end_ns, log_time_order=True, reverse=reverse):
                    yield RecordedMessage(ch.topic, msg.log_time, msg.publish_time, bytes(msg.data), ch.metadata.get("format", ""))
            except READ_ERRORS as e:
                raise RecordingError(f"{path}: damaged recording ({type(e).__name__}: {e}); try `swarm recover {path}`") from None

    def messages(self, start_ns: int | None = None, end_ns: int | None = None, topics: list[str] | None = None, reverse: bool = False) -> Iterator[RecordedMessage]:
        """Messages in log-time order (over every part), those with start_ns <= log_time < end_ns;
        newest first with `reverse`. Read lazily through the chunk indexes: only the chunks that hold
        these topics are read, and only as far as the caller iterates."""
        its = [self._part_messages(p, start_ns, end_ns, topics, reverse) for p in self.parts]
        if len(its) == 1:
            yield from its[0]
        else:
            yield from heapq.merge(*its, key=lambda m: m.log_time, reverse=reverse)


def recording_parts(path: Path) -> list[Path]:
    """run.mcap and the continuation files a restarted recorder wrote beside it (run.1.mcap, ...)."""
    path = Path(path)
    parts = [path]
    k = 1
    while (p := path.with_name(f"{path.stem}.{k}{path.suffix}")).exists():
        parts.append(p)
        k += 1
    return parts


def is_finished(path: Path) -> bool:
    """The file ends with the MCAP magic: its writer called finish() (or it was recovered)."""
    path = Path(path)
    size = path.stat().st_size
    if size < 2 * len(MAGIC):
        return False
    with open(path, "rb") as fh:
        fh.seek(size - len(MAGIC))
        return fh.read() == MAGIC


def recording_counts(path: Path) -> Counter[str]:
    """Messages per topic that reached the recorder, over run.mcap and its continuation files
    (summary section, or a full read of a part that has none; plus what a `--record viz` recorder
    left out)."""
    total: Counter[str] = Counter()
    for p in recording_parts(path):
        total.update(summary_counts(p) or channel_counts(p))
    total.update(not_kept_counts(path))
    return total


def read_metadata(path: Path) -> dict[str, str]:
    """The `run` metadata record, read from the front of the file (works on a cut file too)."""
    out: dict[str, str] = {}
    try:
        with open(path, "rb") as fh:
            for rec in StreamReader(fh).records:
                if isinstance(rec, Metadata) and rec.name == "run":
                    out = dict(rec.metadata)
                    break
    except READ_ERRORS:
        pass
    return out


def open_recording(path: Path) -> Recording:
    """A finished MCAP recording (with its continuation files), or RecordingError naming what is
    wrong with a file."""
    path = Path(path)
    summary = _finished_summary(path)
    more = [(p, _finished_summary(p)) for p in recording_parts(path)[1:]]
    return Recording(path, summary, read_metadata(path), more)


def not_finished(path: Path) -> RecordingError:
    """The error of an MCAP file cut short (no summary section), the same for every command that
    reads recordings: `swarm inspect` (after reading it through) and `swarm replay` alike."""
    size = Path(path).stat().st_size
    return RecordingError(f"{path}: truncated MCAP ({size} bytes, no summary section: was its writer killed?); `swarm recover {path}` rebuilds it")


def _finished_summary(path: Path):
    """The summary section of one finished MCAP file, or RecordingError."""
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
        raise not_finished(path)
    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except READ_ERRORS as e:
        raise RecordingError(f"{path}: damaged MCAP summary ({e}); `swarm recover {path}` rebuilds it") from None
    if summary is None:
        raise RecordingError(f"{path}: MCAP without a summary section; `swarm recover {path}` rebuilds it")
    return summary
