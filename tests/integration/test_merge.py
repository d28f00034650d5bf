"""`swarm merge`: the shards of a run across hosts, each recording what swarm.core.keys.shard_patterns
gives it, merge into one file that reads exactly as the one-host recording: the same messages,
the same replayed summary, the same seq tally."""

from __future__ import annotations

import fnmatch
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from swarm.cli import main
from swarm.core.errors import RecordingError
from swarm.core.keys import shard_patterns
from swarm.recorder.log import read_log
from swarm.recorder.merge import merge_recordings
from swarm.recorder.reader import iter_recording, metadata_records
from swarm.recorder.seqs import seq_report
from swarm.recorder.summary import summarize, summary_differences
from tests.integration.util import finish, start_up


def _matches(topic: str, patterns: list[str]) -> bool:
    return any(fnmatch.fnmatchcase(topic, p.replace("/**", "/*")) for p in patterns)


def _shard(src: Path, dst: Path, keep, with_meta: bool) -> int:
    """A copy of `src` with the messages `keep(topic)` (and, for the head's, its metadata)."""
    n = 0
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        w = Writer(fo, compression=CompressionType.ZSTD)
        w.start()
        chans: dict[int, int] = {}
        schemas: dict[int, int] = {}
        for schema, ch, msg in r.iter_messages(log_time_order=False):
            if not keep(ch.topic):
                continue
            if ch.id not in chans:
                sid = 0
                if schema is not None:
                    sid = schemas.setdefault(schema.id, w.register_schema(schema.name, schema.encoding, schema.data))
                chans[ch.id] = w.register_channel(ch.topic, ch.message_encoding, schema_id=sid, metadata=dict(ch.metadata))
            w.add_message(chans[ch.id], log_time=msg.log_time, data=msg.data, publish_time=msg.publish_time)
            n += 1
        with open(src, "rb") as fm:
            for m in make_reader(fm).iter_metadata():
                if m.name == "run" or (with_meta and m.name != "seq_tally"):  # every recorder writes the run's
                    w.add_metadata(m.name, dict(m.metadata))
        w.finish()
    return n


@pytest.fixture(scope="module")
def one_host_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("merge")
    p, _, out = start_up(tmp, "mrg", "--scenario", "circle", "--agents", "4", "--time-limit", "0.45", "--admm-iters", "3", "--period-ms", "120", "--delay-prob", "0.3", "--seed", "2")
    assert finish(p, 120) in (0, 1), p.text
    return "mrg", Path(out)


def test_shards_merge_back_into_the_one_host_recording(one_host_run, tmp_path):
    run, out = one_host_run
    src = out / "run.mcap"
    head_p, host_p = shard_patterns(run, [0, 1], rest=True), shard_patterns(run, [2, 3], rest=False)
    a, b = tmp_path / "head.mcap", tmp_path / "host.mcap"
    na = _shard(src, a, lambda t: not (t.startswith(f"swarm/{run}/out/") or t.startswith(f"swarm/{run}/in/")) or _matches(t, head_p), True)
    nb = _shard(src, b, lambda t: _matches(t, host_p), False)
    total = sum(1 for _ in iter_recording(src))
    assert na + nb == total and nb > 0  # the shards partition the recording

    rc = main(["merge", str(a), str(b), "-o", str(tmp_path / "run.mcap")])
    assert rc == 0
    merged = tmp_path / "run.mcap"
    key = lambda m: (m.log_time, m.topic, m.data)
    assert sorted(map(key, iter_recording(merged))) == sorted(map(key, iter_recording(src)))
    assert metadata_records(merged)["run"] == metadata_records(src)["run"]
    # the replayed summary of the merged file equals the one-host one's, and the run's summary.json
    live = json.loads((out / "summary.json").read_text())
    again = summarize(read_log(merged))
    assert summary_differences(summarize(read_log(src)), again) == []
    assert summary_differences(live, again) == [] or set(summary_differences(live, again)) <= {"messages.recorded_bytes"}
    # a shard alone misses messages, and says so; the merge does not
    assert seq_report(a, run)["missing"] > 0 and seq_report(merged, run)["missing"] == seq_report(src, run)["missing"]


def test_merge_refuses_what_it_cannot_merge(one_host_run, tmp_path):
    run, out = one_host_run
    with pytest.raises(RecordingError, match="no such recording"):
        merge_recordings([tmp_path / "nope.mcap"], tmp_path / "x.mcap")
    with pytest.raises(RecordingError, match="overwrite"):
        merge_recordings([out / "run.mcap"], out / "run.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((out / "run.mcap").read_bytes()[:5000])
    with pytest.raises(RecordingError, match="did not finish"):
        merge_recordings([out / "run.mcap", cut], tmp_path / "y.mcap")
    assert main(["merge", str(cut), "-o", str(tmp_path / "z.mcap")]) == 2
