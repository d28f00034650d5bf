"""`swarm inspect`: what a recording holds — channels, message counts per kind, duration, run config, seed, success.

Everything but the verdict comes from the MCAP summary section (statistics, channels and their
message counts, chunk indexes) and the recorder's metadata (the kinds of the envelopes it kept,
what a `--record viz` recorder left out); the verdict from `read_results`, which reads only the
control channel's chunks and the metrics channels from the end. No message is read through. A
file without a summary section (its writer was killed) is read through once instead, and the
report says so.
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import msgpack

from swarm.core.errors import RecordingError, SwarmError
from swarm.core.keys import parse_key
from swarm.recorder.log import LogBuilder, read_results
from swarm.recorder.reader import (
    ARRIVAL,
    MAGIC,
    is_finished,
    iter_recording,
    not_finished,
    open_recording,
    read_metadata,
    recording_parts,
)
from swarm.recorder.summary import one_shot_result, summarize
from swarm.run.outputs import task_outcome

__all__ = ["format_report", "inspect_recording", "kind_of", "needs_scan"]


def kind_of(data: bytes) -> str:
    """The kind an envelope's bytes claim (`malformed` when they are no msgpack map with one)."""
    try:
        env = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except (ValueError, TypeError, msgpack.UnpackException, msgpack.ExtraData):
        return "malformed"
    return str(env.get("kind", "malformed")) if isinstance(env, dict) else "malformed"


def _viz_kind(topic: str) -> str:
    return "viz:" + topic.split("/")[2] if topic.count("/") >= 2 else "viz"


def _topic_kind(topic: str, fc: bool) -> str:
    """A raw channel's kind from its topic, for a recording without the recorder's kinds record
    (the metrics key carries several kinds: grouped as `metrics/*`)."""
    k = parse_key(topic)
    if k is None:
        return "other"
    if k.section in ("out", "in") and k.link is not None:
        return ("plan" if fc else "copy") if k.link[2] == "lg" else "consensus"
    if k.section in ("state", "sim"):
        return "state"
    return {"metrics": "metrics/*", "control": "control", "decision": "decision", "cmd": "cmd"}.get(k.section, k.section)


def needs_scan(path: Path) -> bool:
    """An MCAP file (or a continuation file of it) that has no summary section: its writer was killed."""
    path = Path(path)
    if not path.is_file():
        return False
    with open(path, "rb") as fh:
        if fh.read(len(MAGIC)) != MAGIC:
            return False
    return any(not is_finished(p) for p in recording_parts(path))


def inspect_recording(path: Path, progress=None) -> dict:
    """A JSON-able report; raises RecordingError for a file that is not MCAP. `unreadable` says why
    an MCAP file is no finished recording of a run (cut short, damaged, no run configuration in it:
    what `swarm replay` refuses it for), None when it is one. `progress(bytes read, bytes)` follows
    the read-through of a file without a summary section."""
    path = Path(path)
    if needs_scan(path):
        report, log, err = _scan(path, progress)
        report["unreadable"] = str(next(not_finished(p) for p in recording_parts(path) if not is_finished(p)))
    else:
        report, log, err = _from_summary(path)
        report["unreadable"] = err
    channels = report.pop("_channels", None)
    if log is None:
        report["note"] = err
        return report
    if report.get("kinds_from") == "topics":
        fc = log.schedule.method == "fc"
        report["kinds"] = _kinds_by_topic(channels, fc)
    return _verdict(report, log)


def _channel_groups(channels: list[dict]) -> dict:
    groups: dict[str, list] = {}
    for c in channels:
        g = re.sub(r"/\d+(?=/|$)", "/*", c["topic"])
        e = groups.setdefault(g, [0, 0, c["message_encoding"], c["schema"]])
        e[0] += 1
        e[1] += c["count"]
    return {g: {"channels": v[0], "messages": v[1], "encoding": v[2], "schema": v[3]} for g, v in sorted(groups.items())}


def _kinds_by_topic(channels: list[dict], fc: bool) -> dict:
    k: Counter = Counter()
    for c in channels:
        if c["fmt"] == "envelope":
            k[_topic_kind(c["topic"], fc)] += c["count"]
        elif c["fmt"] == "liveliness":
            k["liveliness"] += c["count"]
        elif c["fmt"] == ARRIVAL:
            k["arrival"] += c["count"]
        else:
            k[_viz_kind(c["topic"])] += c["count"]
    return dict(sorted(k.items()))


def _base(rec_path: Path, parts: list[Path], run: str, record: str, channels: list[dict], start_ns: int, end_ns: int, n: int, chunks: int | None) -> dict:
    return {
        "file": str(rec_path),
        "bytes": sum(p.stat().st_size for p in parts),
        "parts": [str(p) for p in parts],  # run.mcap and the continuation files of restarted recorders
        "chunks": chunks,
        "run": run,
        "record": record,  # what the recorder kept: all, viz (swarm.recorder.modes)
        "started_ns": start_ns,
        "duration_s": (end_ns - start_ns) / 1e9 if n else 0.0,
        "messages": n,
        "raw_messages": sum(c["count"] for c in channels if c["fmt"] != "viz"),
        "arrivals": sum(c["count"] for c in channels if c["fmt"] == ARRIVAL),  # proxy deliveries: header only
        "viz_messages": sum(c["count"] for c in channels if c["fmt"] == "viz"),
        "channel_groups": _channel_groups(channels),
        "channels": channels,
        "config": None,
        "seed": None,
        "success": None,
    }


def _from_summary(path: Path):
    """(report, results log or None, why not) from the summary section and the metadata alone."""
    rec = open_recording(path)
    channels = [dict(c.__dict__) for c in rec.channels]
    report = _base(rec.path, rec.parts, rec.run, rec.record, channels, rec.start_ns, rec.end_ns, rec.message_count, rec.chunks)
    report["read"] = "summary"
    report["not_kept"] = sum(rec.raw_counts().values()) - sum(c["count"] for c in channels if c["topic"].startswith("swarm/"))
    kinds = rec.kinds()
    if kinds is None:
        report["kinds_from"] = "topics"  # an older recording, or a recovered one: no kinds record
        report["kinds"] = _kinds_by_topic(channels, False)
    else:
        report["kinds_from"] = "recorder"
        for c in channels:
            if c["fmt"] == "liveliness":
                kinds["liveliness"] += c["count"]
            elif c["fmt"] == ARRIVAL:
                kinds["arrival"] += c["count"]
            elif c["fmt"] == "viz":
                kinds[_viz_kind(c["topic"])] += c["count"]
        report["kinds"] = dict(sorted(kinds.items()))
    report["_channels"] = channels
    try:
        return report, read_results(path), None
    except SwarmError as e:
        return report, None, str(e)


def _scan(path: Path, progress):
    """(report, log or None, why not) from one read through every part (no summary section)."""
    parts = recording_parts(path)
    meta = read_metadata(path)
    run = meta.get("run", "")
    sizes = [p.stat().st_size for p in parts]
    total, done = sum(sizes), 0
    chans: dict[str, dict] = {}
    kinds: Counter = Counter()
    lo = hi = None
    n = 0
    builder = LogBuilder(path, run, meta.get("connect"))
    for p, size in zip(parts, sizes):
        tick = None if progress is None else (lambda pos, _s, base=done: progress(base + pos, total))
        for m in iter_recording(p, tick):
            n += 1
            lo = m.log_time if lo is None else min(lo, m.log_time)
            hi = m.log_time if hi is None else max(hi, m.log_time)
            c = chans.setdefault(m.topic, {"topic": m.topic, "message_encoding": m.encoding, "schema": m.schema, "fmt": m.fmt, "count": 0})
            c["count"] += 1
            if m.fmt == "envelope":
                kinds[kind_of(m.data)] += 1
                builder.feed(m)
            elif m.fmt == "liveliness":
                kinds["liveliness"] += 1
            elif m.fmt == ARRIVAL:
                kinds["arrival"] += 1
            else:
                kinds[_viz_kind(m.topic)] += 1
        done += size
    if progress is not None:
        progress(total, total)
    if n == 0 and not run:
        raise RecordingError(f"{path}: truncated MCAP ({total} bytes, no summary section and no complete record to read; was its writer killed?)")
    channels = sorted(chans.values(), key=lambda c: c["topic"])
    report = _base(path, parts, run, meta.get("record", "all"), channels, lo or 0, hi or 0, n, None)
    report["read"] = "scan"
    report["note_scan"] = f"no summary section (its writer was killed?): every message read; `swarm recover {path}` rebuilds the file"
    report["kinds"] = dict(sorted(kinds.items()))
    log = builder.finish(Counter({c["topic"]: c["count"] for c in channels}), lo or 0, hi or 0)
    return report, log, builder.error or (None if log is not None else f"{path}: no setup message in what is left of the recording, so no run configuration")


def _verdict(report: dict, log) -> dict:
    if log.receding:
        return _inspect_mpc(report, log)
    plan = log.schedule
    sc, ad, de = plan.scenario, plan.admm, plan.delay
    report["config"] = {
        "method": ad.method,
        "n_agents": sc.n_agents,
        "K": sc.K,
        "dt": sc.dt,
        "r_min": sc.r_min,
        "delay_prob": de.delay_prob,
        "max_delay": de.max_delay,
        "drop_prob": de.drop_prob,
        "iterations": plan.iterations,
        "period_ms": log.deploy.get("period_ms"),
        "global_update": ad.global_update,
    }
    report["seed"] = plan.seed
    report["finals"] = f"{len(log.finals)}/{log.n}"
    try:
        s = one_shot_result(log).summary
    except SwarmError as e:
        report["note"] = str(e)
        return report
    report["success"] = s["success"]
    report["outcome"] = {k: s[k] for k in ("collisions", "min_separation", "makespan_s", "cost")} | {"max_goal_error": max(s["goal_errors"])}
    return report


def _inspect_mpc(report: dict, log) -> dict:
    """The MPC part of the report: the run's setup, and the sim's verdict when the run completed."""
    mpc, sim, sc = log.schedule, log.spec.sim, log.scenario
    de = mpc.delay
    report["mpc"] = True
    report["config"] = {
        "scenario": mpc.scenario,
        "method": mpc.method,
        "n_agents": log.n,
        "model": sc.model.name,
        "K": sc.K,
        "dt": sc.model.dt,
        "r_min": sc.r_min,
        "delay_prob": de.delay_prob,
        "max_delay": de.max_delay,
        "drop_prob": de.drop_prob,
        "admm_iters": mpc.iters_per_step,
        "k_neighbours": mpc.k_neighbours,
        "period_ms": log.deploy.get("period_ms"),
        "backend": mpc.backend,
        "pacing": "realtime" if sim.realtime else "lock-step",
        "time_limit": sc.time_limit,
    }
    report["seed"] = de.seed
    # what reached the recorder (a --record viz file counted them without keeping them)
    report["states"] = int(sum(c for t, c in log.counts.items() if (k := parse_key(t)) is not None and k.section == "sim" and k.rest == ("state",)))
    report["commands"] = int(sum(c for t, c in log.counts.items() if (k := parse_key(t)) is not None and k.section == "cmd"))
    report["finals"] = f"{len(log.finals)}/{log.n}"
    if log.skipped:
        report["skipped"] = dict(sorted(log.skipped.items()))
    try:
        s = summarize(log)
    except SwarmError as e:
        report["note"] = str(e)
        last = log.states[-1][1] if log.states else {}
        report["progress"] = {"step": last.get("step"), "sim_time_s": last.get("t"), "reached": last.get("reached"), "fallbacks": last.get("fallbacks")}
        return report
    report["success"] = s["success"]
    report["outcome"] = {k: s.get(k) for k in ("end", "steps", "collisions", "min_separation", "makespan_s", "sim_time_s", "cost", "fallbacks", "missing_commands", "reached", "deliveries", "deadlocks")}
    report["outcome"] = {k: v for k, v in report["outcome"].items() if v is not None or k == "makespan_s"}
    report["outcome"]["max_goal_error"] = max(s["goal_errors"]) if s["goal_errors"] else None
    report["outcome"]["task"] = task_outcome(s)  # what the scenario's task judges, as on the result lines
    return report


def _format_mpc(r: dict, lines: list[str]) -> None:
    c = r.get("config")
    if c:
        lines.append(
            f"config    {c['scenario']} MPC  {c['method']}  N={c['n_agents']}  {c['model']}  K={c['K']}  dt={c['dt']:g} s  r_min={c['r_min']:g} m  P_delay={c['delay_prob']:g}  "
            f"d_max={c['max_delay']}  drop={c['drop_prob']:g}  {c['admm_iters']} iterations/step  period={c['period_ms'] if c['period_ms'] is None else format(c['period_ms'], 'g')} ms  "
            f"{c['pacing']}  {c['backend']}  time limit {c['time_limit']:g} s"
        )
        lines.append(f"seed      {r['seed']}")
        lines.append(f"recorded  {r['states']} sim states, {r['commands']} commands" + (" (counted, not kept: --record viz)" if r.get("record") == "viz" else "") + f", agent finals {r['finals']}")
    if r.get("success") is not None:
        o = r["outcome"]
        ms = "never" if o.get("makespan_s") is None else f"{o['makespan_s']:.2f} s"
        lines.append(
            f"success   {r['success']}  (end: {o.get('end')}, makespan {ms}, {o.get('steps')} steps, sim time {o.get('sim_time_s', 0):.2f} s, collisions {o.get('collisions')}, "
            f"min separation {o['min_separation']:.3f} m, fallbacks {o.get('fallbacks')}; {'  '.join(o['task'])})"
        )
    else:
        p = r.get("progress")
        lines.append(f"success   unknown  ({r.get('note', 'no sim_final')})" + (f"; last state: step {p['step']}, t {p['sim_time_s']}, reached {p['reached']}, fallbacks {p['fallbacks']}" if p and p.get("step") is not None else ""))
    if r.get("skipped"):
        lines.append("skipped   " + "  ".join(f"{k} {n}" for k, n in r["skipped"].items()) + "  (recorded messages read that do not decode or make no sense; not used)")


def format_report(r: dict, all_channels: bool = False) -> str:
    mb = r["bytes"] / 1e6
    state = f"{r['chunks']} chunks, finished" if r.get("read") != "scan" else "no summary section: read through"
    lines = [
        f"file      {r['file']}  ({mb:.2f} MB, {state})" + (f"  + {len(r['parts']) - 1} continuation file(s) of restarted recorders" if len(r.get("parts", [])) > 1 else ""),
        f"run       {r['run'] or '?'}  duration {r['duration_s']:.2f} s  messages {r['messages']} ({r['raw_messages']} raw, {r['viz_messages']} visualisation)"
        + (f"  record viz: {r.get('not_kept', 0)} raw messages counted, not kept" if r.get("record") == "viz" else ""),
    ]
    c = r.get("config")
    if r.get("mpc"):
        _format_mpc(r, lines)
    elif c:
        lines.append(
            f"config    {c['method']}  N={c['n_agents']}  K={c['K']}  dt={c['dt']:g} s  r_min={c['r_min']:g} m  P_delay={c['delay_prob']:g}  d_max={c['max_delay']}  "
            f"drop={c['drop_prob']:g}  iterations={c['iterations']}  period={c['period_ms']:g} ms  global_update={c['global_update']}"
        )
        lines.append(f"seed      {r['seed']}")
    if r.get("mpc"):
        pass
    elif r.get("success") is not None:
        o = r["outcome"]
        ms = "never" if o["makespan_s"] is None else f"{o['makespan_s']:.2f} s"
        lines.append(
            f"success   {r['success']}  (collisions {o['collisions']}, min separation {o['min_separation']:.3f} m, max goal error {o['max_goal_error']:.3f} m, makespan {ms}, cost {o['cost']:.3f})"
        )
    else:
        lines.append(f"success   unknown  ({r.get('note', 'no final plans')})")
    lines.append("kinds     " + "  ".join(f"{k} {n}" for k, n in r["kinds"].items()) + ("  (by topic: the file has no kinds record)" if r.get("kinds_from") == "topics" else ""))
    lines.append("channels")
    if all_channels:
        w = max(len(ch["topic"]) for ch in r["channels"]) if r["channels"] else 10
        for ch in r["channels"]:
            lines.append(f"  {ch['topic']:<{w}}  {ch['count']:>7}  {ch['message_encoding']:<9} {ch['schema'] or '-'}")
    else:
        w = max(len(g) for g in r["channel_groups"]) if r["channel_groups"] else 10
        for g, v in r["channel_groups"].items():
            lines.append(f"  {g:<{w}}  {v['channels']:>4} ch  {v['messages']:>7} msgs  {v['encoding']:<9} {v['schema'] or '-'}")
    return "\n".join(lines)
