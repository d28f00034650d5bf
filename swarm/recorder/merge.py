"""One recording from the shards of a run across hosts: the head's file (the run's every section
but agent messages, and its own agents' messages) and each host's (its agents' messages), merged
by log time into one MCAP that every reader takes as a one-host recording.

Channels are kept as they are (topic, encoding, format, schema); a message recorded by two files
(the same topic and bytes at the same log time) is kept once; the metadata records are the
head's (the first file's), except the seq tally, which is taken again over the merged messages
(swarm/recorder/seqs.py): the union of the shards' tallies, so the file says which messages the
run lost across all its hosts.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from swarm.core.errors import RecordingError
from swarm.recorder.reader import READ_ERRORS, is_finished, metadata_records, recording_parts
from swarm.recorder.seqs import TALLY_METADATA, SeqTally, tally_of_recording

__all__ = ["merge_recordings"]


def _messages(path: Path, k: int) -> Iterator[tuple[int, int, int, str, str, str, str, bytes, str, bytes, bytes]]:
    """(log time, file, order, topic, encoding, format, schema name, schema data, schema encoding,
    data, publish time) of every message of `path` (and its continuation files), in log time; the
    order breaks ties of log time within a file, so heapq never compares further."""
    n = 0
    for part in recording_parts(path):
        with open(part, "rb") as fh:
            try:
                for schema, ch, msg in make_reader(fh).iter_messages(log_time_order=True):
                    n += 1
                    yield (msg.log_time, k, n, ch.topic, ch.message_encoding, ch.metadata.get("format", ""),
                           schema.name if schema is not None else "", schema.data if schema is not None else b"",
                           schema.encoding if schema is not None else "", bytes(msg.data), msg.publish_time)
            except READ_ERRORS as e:
                raise RecordingError(f"{part}: not a readable recording ({type(e).__name__}: {e}); `swarm recover` it first") from None


def merge_recordings(paths: list[Path], out: Path) -> dict:
    """Merge the shard files `paths` (the head's first) into `out`; returns what was written."""
    if len(paths) < 1:
        raise RecordingError("no recordings to merge")
    for p in paths:
        if not Path(p).is_file():
            raise RecordingError(f"{p}: no such recording")
        if not is_finished(p):
            raise RecordingError(f"{p}: its recorder did not finish it; `swarm recover {p}` first")
    if Path(out).resolve() in {Path(p).resolve() for p in paths}:
        raise RecordingError(f"{out}: the output would overwrite one of the inputs")
    metas = [metadata_records(p) for p in paths]
    meta = metas[0]
    run = (meta.get("run") or {}).get("run")
    if not run:
        raise RecordingError(f"{paths[0]}: no run metadata (is it a swarm recording?)")
    tally = SeqTally(run)
    for p, m in zip(paths, metas):
        if (m.get("run") or {}).get("run") != run:
            raise RecordingError(f"{p}: a recording of another run than {paths[0]}'s ({run})")
        for part in recording_parts(Path(p)):
            tally.merge(tally_of_recording(part, run))
    tmp = Path(out).with_name(Path(out).name + ".part")
    counts = {"messages": 0, "duplicates": 0, "by_file": [0] * len(paths)}
    with open(tmp, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="swarm merge")
        schemas: dict[tuple[str, str, bytes], int] = {}
        channels: dict[tuple[str, str, str, int], int] = {}
        last_t, seen = None, set()
        for t, k, _, topic, enc, fmt, sname, sdata, senc, data, pub in heapq.merge(*(_messages(Path(p), k) for k, p in enumerate(paths))):
            if t != last_t:
                last_t, seen = t, set()
            if (topic, data) in seen:  # the same message recorded by two shards
                counts["duplicates"] += 1
                continue
            seen.add((topic, data))
            sid = 0
            if sname:
                if (sname, senc, sdata) not in schemas:
                    schemas[(sname, senc, sdata)] = w.register_schema(sname, senc, sdata)
                sid = schemas[(sname, senc, sdata)]
            ck = (topic, enc, fmt, sid)
            cid = channels.get(ck)
            if cid is None:
                cid = channels[ck] = w.register_channel(topic=topic, message_encoding=enc, schema_id=sid, metadata={"format": fmt} if fmt else {})
            w.add_message(cid, log_time=t, data=data, publish_time=pub)
            counts["messages"] += 1
            counts["by_file"][k] += 1
        for name, data in meta.items():
            if name != TALLY_METADATA:
                w.add_metadata(name, data)
        w.add_metadata(TALLY_METADATA, {"tally": tally.to_json()})
        w.finish()
    tmp.replace(out)
    return {**counts, "out": str(out), "channels": len(channels), "files": [str(p) for p in paths]}
