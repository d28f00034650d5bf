"""`swarm inspect`: what a recording holds — channels, message counts per kind, duration, run config, seed, success."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import msgpack

from swarm.core.errors import SwarmError
from swarm.recorder.log import read_log
from swarm.recorder.reader import ARRIVAL, open_recording
from swarm.recorder.summary import one_shot_result, summarize

__all__ = ["format_report", "inspect_recording"]


def _kind(data: bytes) -> str:
    try:
        env = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except (ValueError, TypeError, msgpack.UnpackException, msgpack.ExtraData):
        return "malformed"
    return str(env.get("kind", "malformed")) if isinstance(env, dict) else "malformed"


def inspect_recording(path: Path) -> dict:
    """A JSON-able report; raises RecordingError for a file that is not a finished MCAP."""

    rec = open_recording(path)
    kinds: Counter = Counter()
    for m in rec.messages():
        if m.fmt == "envelope":
            kinds[_kind(m.data)] += 1
        elif m.fmt == "liveliness":
            kinds["liveliness"] += 1
        elif m.fmt == ARRIVAL:
            kinds["arrival"] += 1
        else:
            kinds["viz:" + m.topic.split("/")[2] if m.topic.count("/") >= 2 else "viz"] += 1
    groups: dict[str, list] = {}
    for c in rec.channels:
        g = re.sub(r"/\d+(?=/|$)", "/*", c.topic)
        e = groups.setdefault(g, [0, 0, c.message_encoding, c.schema])
        e[0] += 1
        e[1] += c.count
    report: dict = {
        "file": str(rec.path),
        "bytes": rec.bytes,
        "parts": [str(p) for p in rec.parts],  # run.mcap and the continuation files of restarted recorders
        "chunks": rec.chunks,
        "run": rec.run,
        "started_ns": rec.start_ns,
        "duration_s": rec.duration_s,
        "messages": rec.message_count,
        "raw_messages": sum(c.count for c in rec.channels if c.fmt != "viz"),
        "arrivals": sum(c.count for c in rec.channels if c.fmt == ARRIVAL),  # proxy deliveries: header only
        "viz_messages": sum(c.count for c in rec.channels if c.fmt == "viz"),
        "kinds": dict(sorted(kinds.items())),
        "channel_groups": {g: {"channels": v[0], "messages": v[1], "encoding": v[2], "schema": v[3]} for g, v in sorted(groups.items())},
        "channels": [c.__dict__ for c in rec.channels],
        "config": None,
        "seed": None,
        "success": None,
    }
    try:
        log = read_log(path)
    except SwarmError as e:
        report["note"] = str(e)
        return report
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
    report["states"] = len(log.states)
    report["commands"] = len(log.cmds)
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
        lines.append(f"recorded  {r['states']} sim states, {r['commands']} commands, agent finals {r['finals']}")
    if r.get("success") is not None:
        o = r["outcome"]
        ms = "never" if o.get("makespan_s") is None else f"{o['makespan_s']:.2f} s"
        extra = "".join(f", {k} {o[k]}" for k in ("reached", "deliveries", "deadlocks") if k in o)
        lines.append(
            f"success   {r['success']}  (end: {o.get('end')}, makespan {ms}, {o.get('steps')} steps, sim time {o.get('sim_time_s', 0):.2f} s, collisions {o.get('collisions')}, "
            f"min separation {o['min_separation']:.3f} m, max goal error {o['max_goal_error']:.3f} m, fallbacks {o.get('fallbacks')}{extra})"
        )
    else:
        p = r.get("progress")
        lines.append(f"success   unknown  ({r.get('note', 'no sim_final')})" + (f"; last state: step {p['step']}, t {p['sim_time_s']}, reached {p['reached']}, fallbacks {p['fallbacks']}" if p and p.get("step") is not None else ""))
    if r.get("skipped"):
        lines.append("skipped   " + "  ".join(f"{k} {n}" for k, n in r["skipped"].items()) + "  (recorded messages that do not decode or make no sense; not used)")


def format_report(r: dict, all_channels: bool = False) -> str:
    mb = r["bytes"] / 1e6
    lines = [
        f"file      {r['file']}  ({mb:.2f} MB, {r['chunks']} chunks, finished)" + (f"  + {len(r['parts']) - 1} continuation file(s) of restarted recorders" if len(r.get("parts", [])) > 1 else ""),
        f"run       {r['run'] or '?'}  duration {r['duration_s']:.2f} s  messages {r['messages']} ({r['raw_messages']} raw, {r['viz_messages']} visualisation)",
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
    lines.append("kinds     " + "  ".join(f"{k} {n}" for k, n in r["kinds"].items()))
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
