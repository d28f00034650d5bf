"""`swarm recover`: a finished MCAP rebuilt from one whose writer was killed.

The recorder closes a chunk every second, so a killed recorder leaves the header, the
metadata and every completed chunk on disk, followed by at most one torn record. The
records are read in order until the first incomplete one; every schema, channel, message
and metadata record before it is written again into a new file with a summary section. A
complete chunk whose bytes were damaged (its CRC or its compressed stream) is skipped and
counted, with the messages after it whose channel was declared in it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from swarm.core.errors import RecordingError
from swarm.recorder.reader import MAGIC, READ_ERRORS, recording_parts
from swarm.recorder.writer import CHUNK_SIZE, PROFILE

__all__ = ["RecoverResult", "recover", "recover_run"]


class _Counting:
    """A read-only file wrapper that knows how far the reader got."""

    def __init__(self, fh) -> None:
        self.fh = fh
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        b = self.fh.read(n)
        self.pos += len(b)
        return b

    def readable(self) -> bool:
        return True


@dataclass(frozen=True)
class RecoverResult:
    out: Path
    messages: int
    chunks: int
    channels: int
    bytes_read: int  # up to the end of the last complete record
    bytes_lost: int  # the torn tail
    was_finished: bool
    damaged_chunks: int = 0  # complete chunks that did not read back (skipped)
    orphaned: int = 0  # messages dropped after them: their channel was declared in a damaged chunk


def recover(src: Path, out: Path | None = None, progress=None) -> RecoverResult:
    """`src` rebuilt into `out` (default src.recovered.mcap); `progress(bytes read, bytes)`."""
    src = Path(src)
    if not src.is_file():
        raise RecordingError(f"{src}: no such file")
    out = Path(out) if out is not None else src.with_name(src.stem + ".recovered.mcap")
    if out.resolve() == src.resolve():
        raise RecordingError(f"{out}: the output must differ from the input")
    size = src.stat().st_size
    with open(src, "rb") as fh:
        if fh.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{src}: not an MCAP file (no MCAP magic at the start): nothing to recover")
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    n_msgs = n_chunks = damaged = orphaned = 0
    good = len(MAGIC)
    finished = False
    tmp = out.with_name(out.name + ".part")
    with open(src, "rb") as raw, open(tmp, "wb") as dst:
        cr = _Counting(raw)
        w = Writer(dst, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="swarm-recover")
        reader = StreamReader(cr, emit_chunks=True, validate_crcs=True)
        records = reader.records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                finished = True
                break
            except READ_ERRORS:
                break  # the torn tail: everything before it is kept
            inner = [rec]
            if isinstance(rec, Chunk):
                try:
                    inner = list(breakup_chunk(rec, validate_crc=True))
                    n_chunks += 1
                except READ_ERRORS:  # a whole record that does not read back: damaged, not torn
                    inner = []
                    damaged += 1
            for r in inner:
                if isinstance(r, Schema) and r.id not in schemas:
                    schemas[r.id] = w.register_schema(r.name, r.encoding, r.data)
                elif isinstance(r, Channel) and r.id not in channels:
                    channels[r.id] = w.register_channel(r.topic, r.message_encoding, schemas.get(r.schema_id, 0), r.metadata)
                elif isinstance(r, Message) and r.channel_id in channels:
                    w.add_message(channels[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
                    n_msgs += 1
                elif isinstance(r, Message):
                    orphaned += 1
                elif isinstance(r, Metadata):
                    w.add_metadata(r.name, dict(r.metadata))
                elif isinstance(r, Attachment):
                    w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
            good = cr.pos
            if progress is not None:
                progress(good, size)
        w.finish()
    os.replace(tmp, out)
    return RecoverResult(out, n_msgs, n_chunks, len(channels), good, max(0, size - good), finished, damaged, orphaned)


def recover_run(src: Path, out: Path | None = None, progress=None) -> list[RecoverResult]:
    """`src` and its continuation files (src.1.mcap, ... of restarted recorders), each rebuilt;
    the outputs are named the same way (out, out.1.mcap, ...) so they read as one recording again.
    `progress(bytes read, bytes)` over all the parts."""
    src = Path(src)
    out = Path(out) if out is not None else src.with_name(src.stem + ".recovered.mcap")
    parts = recording_parts(src) if src.is_file() else [src]
    total = sum(p.stat().st_size for p in parts if p.is_file())
    results, done = [], 0
    for k, part in enumerate(parts):
        tick = None if progress is None else (lambda pos, _size, base=done: progress(base + pos, total))
        results.append(recover(part, out if k == 0 else out.with_name(f"{out.stem}.{k}{out.suffix}"), tick))
        done += part.stat().st_size
    return results
