"""Writes raw Zenoh payloads into an MCAP file: one channel per key, msgpack encoding, plus the
visualisation channels derived from them (Foxglove protobuf schemas, JSON plot channels)."""

from __future__ import annotations

import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from swarm.core.wire import MAX_BYTES

__all__ = ["CHUNK_SIZE", "PROFILE", "McapRecorder"]

# The writer closes a chunk once it exceeds chunk_size, i.e. after one more message; leave
# room for the largest message we accept so no chunk exceeds 256 KiB.
CHUNK_SIZE = 256 * 1024 - 16 * 1024
PROFILE = "swarm"


class McapRecorder:
    """Append-only MCAP writer. `flush()` closes the open chunk so a later kill loses nothing before it."""

    def __init__(self, path: Path, run: str, metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")
        self._w = Writer(self._fh, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="swarm-recorder")
        self._w.add_metadata("run", {"run": run, "started_ns": str(time.time_ns()), **(metadata or {})})
        self._channels: dict[tuple[str, str], int] = {}  # (topic, format): an `in` topic may hold both
        self._viz_channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.viz_count = 0
        self.viz_bytes = 0
        self.count = 0
        self.bytes = 0
        self.oversized = 0
        self._closed = False

    def _channel(self, key: str, fmt: str) -> int:
        cid = self._channels.get((key, fmt))
        if cid is None:
            cid = self._w.register_channel(topic=key, message_encoding="msgpack", schema_id=0, metadata={"format": fmt})
            self._channels[key, fmt] = cid
        return cid

    def add(self, key: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None, fmt: str = "envelope") -> bool:
        """One raw message; False if it was not written (the file is closed, or the message is oversized)."""
        if self._closed:
            return False
        if len(data) > MAX_BYTES:
            # recorded elsewhere as a count: keeps the chunk bound; the receivers reject it anyway
            self.oversized += 1
            return False
        cid = self._channel(key, fmt)
        self.count += 1
        self.bytes += len(data)
        self._w.add_message(cid, log_time=log_time_ns, data=data, publish_time=publish_time_ns or log_time_ns, sequence=self.count)
        return True

    def _viz_channel(self, topic: str, encoding: str, schema_name: str, schema_encoding: str, schema_data: bytes) -> int:
        cid = self._viz_channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._w.register_schema(name=schema_name, encoding=schema_encoding, data=schema_data)
                self._schemas[schema_name] = sid
            cid = self._w.register_channel(topic=topic, message_encoding=encoding, schema_id=sid, metadata={"format": "viz"})
            self._viz_channels[topic] = cid
        return cid

    def add_viz(self, topic: str, encoding: str, schema_name: str, schema_encoding: str, schema_data: bytes, data: bytes, log_time_ns: int) -> None:
        """One visualisation message (protobuf or JSON with its schema); counted apart from the raw traffic."""
        if self._closed:
            return
        cid = self._viz_channel(topic, encoding, schema_name, schema_encoding, schema_data)
        self.viz_count += 1
        self.viz_bytes += len(data)
        self._w.add_message(cid, log_time=log_time_ns, data=data, publish_time=log_time_ns, sequence=self.viz_count)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        if not self._closed:
            self._w.add_metadata(name, data)

    def flush(self) -> None:
        if not self._closed:
            self._w.flush()

    def finish(self) -> None:
        """Write the summary section and close the file; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._w.finish()
        finally:
            self._fh.close()

    @property
    def channels(self) -> dict[tuple[str, str], int]:
        return dict(self._channels)
