"""The MCAP writer: one channel per key, ZSTD chunks <= 256 KiB, readable after finish and after a kill."""

from __future__ import annotations

import numpy as np
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from agent.messages import CopyMsg
from swarm.core.keys import out_key
from swarm.core.wire import decode, encode_message
from swarm.recorder import CHUNK_SIZE, McapRecorder, channel_counts, iter_recording
from swarm.recorder.reader import summary_counts

RUN = "rec"


def _msgs(n: int):
    rng = np.random.default_rng(0)
    for k in range(n):
        src, dst = k % 3, (k + 1) % 3
        m = CopyMsg(src, dst, k, rng.normal(size=(41, 4)), rng.normal(size=(40, 2)), rng.normal(size=(41, 4)), rng.normal(size=(40, 2)), 0.1, 0.001)
        yield out_key(RUN, src, dst, "lg"), encode_message(m, RUN, k + 1)


def test_roundtrip_counts_and_chunk_bound(tmp_path):
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path, RUN)
    sent = list(_msgs(300))  # ~1.2 MB of random (incompressible) arrays: several chunks
    for k, (key, data) in enumerate(sent):
        rec.add(key, data, log_time_ns=1_000 + k)
    rec.finish()
    got = list(iter_recording(path))
    assert [(m.topic, m.data) for m in got] == sent
    assert summary_counts(path) == channel_counts(path)
    assert len(channel_counts(path)) == 3  # one channel per key expression
    with open(path, "rb") as fh:
        chunks = [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) >= 3
    assert all(c.compression == "zstd" for c in chunks)
    assert max(c.uncompressed_size for c in chunks) <= 256 * 1024
    assert CHUNK_SIZE < 256 * 1024
    env = decode(got[0].data, run=RUN, key=got[0].topic)
    assert env.kind == "copy"


def test_flushed_chunks_survive_a_kill(tmp_path):
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path, RUN)
    msgs = list(_msgs(40))
    for k, (key, data) in enumerate(msgs[:30]):
        rec.add(key, data, log_time_ns=k)
    rec.flush()  # what the recorder process does every second
    for k, (key, data) in enumerate(msgs[30:]):
        rec.add(key, data, log_time_ns=100 + k)
    # a kill now: the file holds the flushed chunk, the open one is lost, no summary section
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(path.read_bytes())
    assert summary_counts(killed) is None
    assert [m.data for m in iter_recording(killed)] == [d for _, d in msgs[:30]]
    # a torn write in the middle of a record is tolerated too
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(path.read_bytes() + b"\x06\xff\xff")
    assert len(list(iter_recording(torn))) == 30
    rec.finish()
    assert sum(channel_counts(path).values()) == 40
