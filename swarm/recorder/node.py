"""The recorder process: subscribes `swarm/<run>/**` and writes every sample to run.mcap.

Zenoh callbacks only enqueue; one writer thread owns the file and, from the same samples,
adds the Foxglove visualisation channels (`swarm.recorder.scene.SceneBuilder`). With
`--record viz` it keeps only those and the raw channels a verdict needs (`swarm.recorder.modes`).
With `--foxglove-port` the same thread also serves the visualisation channels live
(`swarm.recorder.viewer.VizServer`: the SDK's log call only queues, so the file is not slowed).
The open chunk is closed every `flush_s` so a killed recorder leaves every completed chunk
readable. It ends on SIGINT / SIGTERM, on the supervisor's control `finish`, or when its parent
is gone, and always calls `finish()` on the way out.
"""

from __future__ import annotations

import json
import queue
import sys
import threading
import time
from pathlib import Path

import msgpack
import zenoh

from swarm.core.errors import MessageError
from swarm.core.keys import RECORDER, SUPERVISOR, control_key, ids_option, parse_key, roster_key, shard_patterns
from swarm.core.lifecycle import Crashed, ShutdownFlag, guarded, node_main, node_parser, parent_alive
from swarm.core.seal import Replays
from swarm.core.transport import client_config, opened
from swarm.core.wire import decode, peek_header
from swarm.recorder.modes import Contents, keeps
from swarm.recorder.reader import ARRIVAL, delivery_ref, mirror_out_topic
from swarm.recorder.scene import RESIDUALS_CHANNEL, SCENE_CHANNEL, SceneBuilder
from swarm.recorder.seqs import TALLY_METADATA, SeqTally
from swarm.recorder.writer import McapRecorder

__all__ = ["main", "run_recorder"]

_STOP = object()
_REFUSED = "refused"  # a queue item: a sample whose seal failed, or a sealed message repeated


def _replay_id(key: str, data: bytes, fmt: str) -> tuple[tuple[str, object], int] | None:
    """((section, sender), seq) of a recorded message, None when it has no header to tell (then
    the tally judges it). An `in` delivery repeats its `out` message's sender and seq: the two
    sections are told apart."""
    k = parse_key(key)
    if k is None or fmt not in ("envelope", ARRIVAL):
        return None
    try:
        h = msgpack.unpackb(data) if fmt == ARRIVAL else peek_header(data)
        src = h["src"] if fmt == "envelope" else (k.link[0] if k.link is not None else None)
        seq = h["seq"]
    except (MessageError, ValueError, TypeError, KeyError, msgpack.UnpackException):
        return None
    return ((k.section, src), seq) if isinstance(seq, int) and src is not None else None


class Deliveries:
    """Which `in` samples repeat the bytes of an `out` message already recorded.

    The proxy republishes an `out/<src>/<dst>/<round>` payload unchanged on `in/<dst>/<src>/<round>`;
    such a sample is recorded as an arrival header holding a reference to the `out` record
    (`reader.delivery_ref`), not as a second copy: lossless, whoever sent it. Anything else on
    `in` (a message seen before its `out`, or one no `out` carried) is recorded in full.
    Bounded: the oldest references are forgotten first (their samples are then kept in full).
    """

    def __init__(self, run: str, limit: int = 200_000) -> None:
        self.out_prefix, self.in_prefix = f"swarm/{run}/out/", f"swarm/{run}/in/"
        self.limit = limit
        self._refs: dict[bytes, None] = {}
        self._lock = threading.Lock()

    def sent(self, key: str, data: bytes) -> None:
        ref = delivery_ref(key, data)
        with self._lock:
            self._refs[ref] = None
            while len(self._refs) > self.limit:
                del self._refs[next(iter(self._refs))]

    def ref(self, key: str, data: bytes) -> bytes | None:
        """The reference to the recorded `out` message with these bytes, or None."""
        out = mirror_out_topic(key)
        if out is None:
            return None
        ref = delivery_ref(out, data)
        with self._lock:
            return ref if ref in self._refs else None


def _peek_kind(data: bytes) -> str:
    """The kind an envelope claims, for one the tally did not decode (an `in` copy, a bad message)."""
    try:
        return str(peek_header(data)["kind"])
    except MessageError:
        return "malformed"


def _viewer(serve: tuple[str, int] | None, run: str):
    """The live view's server, or None (also when it cannot start: the recording goes on without it)."""
    if serve is None:
        return None
    from swarm.recorder.viewer import VizServer

    try:
        srv = VizServer(serve[0], serve[1], name=f"swarm {run}", channels=(SCENE_CHANNEL, RESIDUALS_CHANNEL))
    except RuntimeError as e:
        print(f"no live view: the Foxglove server cannot listen on {serve[0]}:{serve[1]} ({e})", flush=True)
        return None
    print(f"live view on {srv.url} (Foxglove: Open connection -> {srv.url})", flush=True)
    return srv


def run_recorder(connect: str, run: str, out: Path, flush_s: float = 1.0, parent_pid: int | None = None, stop: ShutdownFlag | None = None, viz: bool = True, credentials=None,
                 record: str = "all", serve: tuple[str, int] | None = None, seal=None, shard: tuple[list[int], bool] | None = None, name: str = RECORDER) -> dict:
    """Records the run into `out` (`record`: all or viz, swarm.recorder.modes); with `serve` =
    (host, port) it also serves the visualisation channels live. `shard` = (agent ids, rest): a
    run across hosts, where each host records its agents' messages and the head (rest) also every
    other section (swarm.core.keys.shard_patterns); `swarm recording merge` joins the files."""
    stop = stop or ShutdownFlag()
    q: queue.Queue = queue.Queue()
    rec = McapRecorder(out, run, {"connect": connect, "record": record})
    scene = SceneBuilder(run) if viz or serve is not None else None
    cpu0 = time.process_time()
    backlog = 0
    viz_errors: list[str] = []

    tally = SeqTally(run)
    replays = Replays()
    contents = Contents()
    server = _viewer(serve, run)

    def emit(items) -> None:
        for v in items:
            if viz:
                rec.add_viz(v.topic, v.encoding, v.schema_name, v.schema_encoding, v.schema_data, v.data, v.log_time)
            if server is not None:
                try:
                    server.log(v)
                except Exception as e:  # noqa: BLE001 - nor may the live view
                    viz_errors.append(f"live view: {type(e).__name__}: {e}")

    def write(item) -> None:
        key, data, t, fmt = item
        if fmt == _REFUSED:  # not the run's: counted, never recorded
            tally.rejected[data.reason] += 1
            return
        rid = _replay_id(key, data, fmt)
        if rid is not None:
            try:
                replays.check(*rid)
            except MessageError as e:
                tally.rejected[e.reason] += 1
                return
        kind = tally.add(key, data) if fmt == "envelope" else None  # every publisher's seq numbers: the gaps are lost messages
        if not keeps(record, key):
            contents.left_out(key)
        elif rec.add(key, data, t, fmt=fmt) and fmt == "envelope":
            contents.kept(kind or _peek_kind(data))
        if scene is not None:
            try:
                out_viz = scene.feed(key, data, t, fmt)
            except Exception as e:  # a visualisation bug must never cost the raw recording
                viz_errors.append(f"{type(e).__name__}: {e}")
                return
            emit(out_viz)

    finish_seen = threading.Event()
    ckey = control_key(run)

    deliveries = Deliveries(run)

    def on_sample(sample: zenoh.Sample) -> None:
        now = time.time_ns()
        try:
            key, data = opened(seal, sample)
        except MessageError as e:
            q.put((str(sample.key_expr), e, now, _REFUSED))
            return
        ref = deliveries.ref(key, data) if key.startswith(deliveries.in_prefix) else None
        if ref is not None:
            # the delivery of an `out` message the recording already holds: its arrival and a
            # reference to that record, not a second copy of the payload
            try:
                h = peek_header(data)
                q.put((key, msgpack.packb({"it": h["it"], "seq": h["seq"], "sent": h["sent"], "ref": ref}), now, ARRIVAL))
                return
            except MessageError:
                pass  # the same garbage on out and in: kept as sent, the readers reject it
        if key.startswith(deliveries.out_prefix):
            deliveries.sent(key, data)
        q.put((key, data, now, "envelope"))
        if key == ckey:
            stop_at_finish(key, data)  # enqueued after the control message itself, so it is recorded

    def stop_at_finish(key: str, data: bytes) -> None:
        """The supervisor's `finish` on control ends the recording."""
        try:
            env = decode(data, run=run, key=key)
        except MessageError:
            return
        if env.src == SUPERVISOR and env.payload.get("cmd") == "finish":
            finish_seen.set()
            q.put(_STOP)

    def on_finish(sample: zenoh.Sample) -> None:
        """A host's shard, which does not record control: only its end."""
        try:
            stop_at_finish(*opened(seal, sample))
        except MessageError:
            return

    def on_liveliness(sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        now = time.time_ns()
        q.put((str(sample.key_expr), msgpack.packb({"alive": alive, "t": now}), now, "liveliness"))

    stats: dict = {}
    with zenoh.open(client_config(connect, credentials, run)) as session:
        patterns = [f"swarm/{run}/**"] if shard is None else shard_patterns(run, *shard)
        subs = [session.declare_subscriber(p, guarded(on_sample, q)) for p in patterns]
        rest = shard is None or shard[1]  # the control channel and the roster are the head's to record
        if not rest:  # a host's shard: only the run's end, told on control
            subs.append(session.declare_subscriber(ckey, guarded(on_finish, q)))
        lsub = session.liveliness().declare_subscriber(f"swarm/{run}/roster/**", guarded(on_liveliness, q), history=True) if rest else None
        token = session.liveliness().declare_token(roster_key(run, name))
        last_flush = time.monotonic()
        try:
            while True:
                try:
                    item = q.get(timeout=0.1)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if isinstance(item, Crashed):  # a callback's bug: the file is finished below, swarm up restarts the recorder
                    item.reraise()
                if item is not None:
                    write(item)
                    backlog = max(backlog, q.qsize())
                elif server is not None:
                    server.tick()  # a client that subscribed while the run is quiet gets the scene now
                if time.monotonic() - last_flush >= flush_s:
                    rec.flush()
                    last_flush = time.monotonic()
                if stop.is_set() or not parent_alive(parent_pid):
                    break
        finally:
            token.undeclare()
            for s in subs + ([lsub] if lsub is not None else []):
                s.undeclare()
            # whatever already arrived is written, then the summary section
            while True:
                try:
                    item = q.get_nowait()
                except queue.Empty:
                    break
                if item is not _STOP and not isinstance(item, Crashed):
                    write(item)
            if scene is not None:
                emit(scene.flush(time.time_ns()))
            if server is not None:
                server.stop()
            rec.add_metadata(TALLY_METADATA, {"tally": tally.to_json()})
            for name, data in contents.metadata().items():
                rec.add_metadata(name, data)
            rec.finish()
            stats = {
                "record": record,
                "not_kept": int(sum(contents.not_kept.values())),
                "live_view": server.url if server is not None else None,
                "recorded": rec.count,
                "bytes": rec.bytes,
                "channels": len(rec.channels),
                "oversized": rec.oversized,
                "viz_messages": rec.viz_count,
                "viz_bytes": rec.viz_bytes,
                "file_bytes": rec.path.stat().st_size,
                "viz_errors": len(viz_errors),
                "viz_first_error": viz_errors[0] if viz_errors else "",
                "max_backlog": backlog,  # most samples waiting in the queue at once
                "cpu_s": time.process_time() - cpu0,
                "finish_seen": finish_seen.is_set(),
                "seq": tally.report(),
            }
    return stats


def main(argv: list[str] | None = None) -> int:
    ap = node_parser("swarm-recorder", __doc__)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--flush-s", type=float, default=1.0, help="close the open chunk at least this often (s)")
    ap.add_argument("--no-viz", action="store_true", help="raw channels only, no Foxglove channels")
    ap.add_argument("--record", choices=("all", "viz"), default="all", help="all: every message; viz: the visualisation channels and what the verdict needs")
    ap.add_argument("--foxglove-port", type=int, default=None, help="serve the visualisation channels live on this port (Foxglove WebSocket)")
    ap.add_argument("--foxglove-host", default="127.0.0.1", help="address the live view listens on")
    ap.add_argument("--agents", default=None, help="a run across hosts: record only these agents' messages, e.g. 4-7 (with --rest, and every other section)")
    ap.add_argument("--rest", action="store_true", help="with --agents: also every section that is not agent messages (the head's recorder)")
    ap.add_argument("--name", default=RECORDER, help="roster name (a host's shard: recorder-<host>)")

    def body(a) -> int:
        serve = (a.foxglove_host, a.foxglove_port) if a.foxglove_port is not None else None
        shard = (ids_option("--agents", a.agents), a.rest) if a.agents is not None else None
        stats = run_recorder(a.connect, a.run, a.out, flush_s=a.flush_s, parent_pid=a.parent_pid, viz=not a.no_viz, credentials=a.credentials, record=a.record, serve=serve,
                             seal=a.seal, shard=shard, name=a.name)
        print(json.dumps({"recorder": stats}), flush=True)
        return 0

    return node_main(ap, argv, body)


if __name__ == "__main__":
    sys.exit(main())
