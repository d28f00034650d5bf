"""The summary of a deployed run, computed from the messages the run produced.

One function for both sides of the round trip: the supervisor calls it with what it
received live, `swarm replay --summary` with what the MCAP holds (`runlog_from_recording`).
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim.scenarios.trajopt import circle_swap
from swarm.core.config import to_jsonable
from swarm.core.errors import ConfigError, MessageError, RecordingError
from swarm.core.keys import PROXY, SUPERVISOR
from swarm.core.wire import decode
from swarm.recorder.iteration import IterationRecord, iteration_record, solve_values, stale_values
from swarm.recorder.reader import open_recording
from swarm.recorder.seqs import INCARNATION_SHIFT, seq_report
from swarm.run.inproc import PlanResult, makespan
from swarm.run.metrics import evaluate_trajectories, staleness_stats
from swarm.run.spec import OneShot, RunSpec, is_receding

__all__ = ["RunLog", "deployed_summary", "runlog_from_recording", "summary_differences", "raw_counts", "merge_proxy_stats", "rejections", "not_delivered"]


@dataclass
class RunLog:
    """What a deployed run's messages say (docs/architecture.md §4): setup, per-iteration metrics, finals."""

    plan: object  # swarm.run.spec.OneShot
    deploy: dict  # run, listen, period_ms, phases, agents_local, wait_for, pids, wall_s
    metrics: dict[int, dict[int, IterationRecord]] = field(default_factory=dict)  # agent -> t -> compact record of its metrics
    finals: dict[int, dict] = field(default_factory=dict)
    proxy_stats: dict = field(default_factory=dict)
    decisions: int = 0
    dropped_decisions: int = 0
    counts: Counter = field(default_factory=Counter)  # recorded messages per raw topic
    # for plots and replays: observed sim states (agent -> [(log_ns, x)]), each agent's latest own plan
    states: dict[int, list] = field(default_factory=dict)
    plans: dict[int, np.ndarray] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    skipped: int = 0  # messages that decode but make no sense for the run (counted, not used)
    seq: dict = field(default_factory=dict)  # swarm.recorder.seqs.seq_report of the recording
    # for plots, from a recording only: agent -> t -> (stale_gl_src, rho) of its metrics (ρ over its neighbourhood, itself first)
    links: dict[int, dict[int, tuple[tuple[int, ...], tuple[float, ...]]]] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.plan.scenario.n_agents


def summary_differences(a, b, path: str = "") -> list[str]:
    """The dotted keys where two summaries (nested dicts, compared as JSON) differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in summary_differences(a.get(k), b.get(k), f"{path}.{k}" if path else k)]
    return [] if json.dumps(a) == json.dumps(b) else [path]


def raw_counts(counts: Counter | dict) -> Counter:
    """Only the recorded Zenoh traffic (swarm/...), not the visualisation channels derived from it."""
    return Counter({k: v for k, v in counts.items() if k.startswith("swarm/")})


def merge_proxy_stats(by_incarnation: dict[int, dict]) -> dict:
    """The proxy's counts over all its incarnations (swarm up restarts a dead proxy; each one
    counts from zero and is told apart by its seq's upper bits)."""
    if not by_incarnation:
        return {}
    out: dict = {k: 0 for k in ("received", "forwarded", "dropped", "delayed")}
    rej: Counter = Counter()
    for _, p in sorted(by_incarnation.items()):
        for k in out:
            out[k] += int(p.get(k, 0))
        rej.update(p.get("rejected", {}))
    out["rejected"] = dict(sorted(rej.items()))
    out["incarnations"] = len(by_incarnation)
    return out


def rejections(finals: dict[int, dict], proxy_stats: dict, sim_rejected: dict | None, seq: dict, supervisor: dict | None = None) -> dict:
    """Every process's dropped messages by reason: agents (their finals), the proxy, the sim, and
    the recorder (what it recorded but could not decode: the seq tally's undecodable)."""
    by: dict[str, dict] = {f"agent-{i}": dict(sorted(f["rejected"].items())) for i, f in sorted(finals.items())}
    by["proxy"] = dict(sorted(proxy_stats.get("rejected", {}).items()))
    if sim_rejected is not None:
        by["sim"] = dict(sorted(sim_rejected.items()))
    by["up"] = dict(sorted((supervisor or {}).items()))
    by["recorder"] = dict(seq.get("undecodable_by_reason", {}))
    total: Counter = Counter()
    for who, d in by.items():
        if who != "recorder":  # the recorder keeps what it cannot decode; the receivers dropped it
            total.update(d)
    return {"rejected": int(sum(total.values())), "rejected_by_reason": dict(sorted(total.items())), "rejected_by_process": by}


def not_delivered(finals: dict[int, dict], dropped: int) -> int:
    """Agent messages sent but neither dropped by the delay model (the proxy's count) nor taken in
    by their receiver: in flight when the run ended, or lost with a dead proxy (sent while it was
    down, or held in it when it died). Hostile messages count in neither `sent` nor `received`."""
    return int(sum(f["sent"] for f in finals.values()) - sum(f["received"] for f in finals.values()) - dropped)


def deployed_summary(log: RunLog):
    """summary.json of a completed deployed run (docs/architecture.md §7) and its trajectories, as a PlanResult."""

    plan, n, run = log.plan, log.n, log.deploy["run"]
    missing = [i for i in range(n) if i not in log.finals]
    if missing:
        raise RecordingError(f"no final plan from agents {missing}: the run did not complete, there is no summary to compute")
    problem = circle_swap(plan.scenario, seed=plan.seed)
    x = np.stack([log.finals[i]["x"] for i in range(n)])
    u = np.stack([log.finals[i]["u"] for i in range(n)])
    ev = evaluate_trajectories(x, u, problem.goals, problem.model.pos_idx, problem.r_min, problem.costs, plan.goal_tol)
    per_t = [[log.metrics[i][t] for i in range(n) if t in log.metrics.get(i, {})] for t in range(plan.iterations)]
    primal = [float(np.sqrt(sum(p.primal**2 for p in ps))) if ps else None for ps in per_t]
    dual = [float(np.sqrt(sum(p.dual**2 for p in ps))) if ps else None for ps in per_t]
    allm = [p for i in sorted(log.metrics) for _, p in sorted(log.metrics[i].items())]
    stale = stale_values(allm)
    solve = solve_values(allm)
    counts = raw_counts(log.counts)
    ps = log.proxy_stats
    d = log.deploy
    summary = {
        "method": plan.admm.method,
        "seed": plan.seed,
        "scenario": problem.name,
        "config": to_jsonable(
            {
                "scenario": plan.scenario,
                "admm": plan.admm,
                "delay": plan.delay,
                "iterations": plan.iterations,
                "goal_tol": plan.goal_tol,
                "geometry": problem.geometry,
                "deploy": {k: d.get(k) for k in ("run", "listen", "period_ms", "phases", "agents_local", "wait_for", "secure")},
            }
        ),
        **ev,
        "makespan_s": makespan(x, problem.goals, problem.model.pos_idx, problem.model.dt, plan.goal_tol),
        "primal_residual": primal,
        "dual_residual": dual,
        "staleness": staleness_stats(stale),
        "messages": {
            "sent": sum(f["sent"] for f in log.finals.values()),
            "received": sum(f["received"] for f in log.finals.values()),
            "dropped_by_proxy": ps.get("dropped", log.dropped_decisions),
            "delayed_by_proxy": ps.get("delayed"),
            "forwarded_by_proxy": ps.get("forwarded"),
            **rejections(log.finals, ps, None, log.seq, d.get("rejected")),
            "not_delivered": not_delivered(log.finals, ps.get("dropped", log.dropped_decisions)),
            "seq": log.seq,
            "recorded": sum(c for k, c in counts.items() if k.startswith(f"swarm/{run}/out/")),
            "recorded_in": sum(c for k, c in counts.items() if k.startswith(f"swarm/{run}/in/")),
            "recorded_total": int(sum(counts.values())),
            "decisions": log.decisions,
        },
        "solver_failures": int(sum(f["failures"] for f in log.finals.values())),
        "timings": {
            "wall_s": d.get("wall_s"),
            "period_ms": d.get("period_ms"),
            "solve_ms_median": float(np.median(solve)) if solve else None,
            "solve_ms_p95": float(np.percentile(solve, 95)) if solve else None,
            "compute_ms_median": float(np.median([p.compute_ms for p in allm])) if allm else None,
            "compute_ms_max": float(np.max([p.compute_ms for p in allm])) if allm else None,
            "comm_ms_median": float(np.median([p.comm_ms for p in allm])) if allm else None,
            "late_iterations": int(sum(int(p.late) for p in allm)),
            "skipped_iterations": int(sum(p.skipped for p in allm)),
            "iterations_per_agent": [log.finals[i]["iterations"] for i in range(n)],
        },
        "pids": dict(d.get("pids") or {}),
        "restarts": dict(d.get("restarts") or {}),
    }
    return PlanResult(to_jsonable(summary), x, u, problem)


def runlog_from_recording(path: Path, start_ns: int | None = None, end_ns: int | None = None) -> RunLog:
    """Rebuild the supervisor's view of a run from its MCAP alone.

    With a window, only metrics, states and plans logged in [start_ns, end_ns) count; the
    run's configuration is read wherever it is."""

    rec = open_recording(path)
    run = rec.run
    plan = None
    deploy: dict = {"run": run, "listen": rec.metadata.get("connect")}
    log_metrics: dict[int, dict[int, IterationRecord]] = {}
    links: dict[int, dict[int, tuple]] = {}
    finals: dict[int, dict] = {}
    proxy_by_inc: dict[int, dict] = {}
    decisions = dropped = 0
    counts: Counter = Counter()
    states: dict[int, list] = {}
    plans: dict[int, np.ndarray] = {}
    skipped = 0
    lo = start_ns if start_ns is not None else -1
    hi = end_ns if end_ns is not None else 1 << 63
    for m in rec.messages():
        if not m.topic.startswith("swarm/"):
            continue
        counts[m.topic] += 1
        if m.fmt != "envelope":
            continue
        inside = lo <= m.log_time < hi
        parts = m.topic.split("/")
        if len(parts) < 3 or (not inside and parts[2] != "control"):
            continue
        if parts[2] == "in" or (parts[2] == "out" and (len(parts) != 6 or parts[5] != ("lg" if plan is not None and plan.admm.method == "fc" else "gl"))):
            continue  # what agents receive, and copies of others' trajectories: counted, not decoded
        try:
            env = decode(m.data, run=run, key=m.topic)
        except MessageError:
            continue  # recorded as sent; the live receivers dropped it too
        k = env.kind
        if k == "control" and env.payload["cmd"] == "setup" and is_receding(env.payload.get("config")):
            raise RecordingError(f"{path}: an MPC run (sim process); its log is read by swarm.recorder.mpc_summary.mpclog_from_recording")
        try:
            plan = _apply(env, parts, m.log_time, plan, deploy, log_metrics, finals, states, plans, links)
        except (KeyError, ValueError, TypeError, IndexError, AttributeError, ConfigError):
            skipped += 1  # decodes, but makes no sense for this run (a hostile or buggy sender): skipped, never a crash
            continue
        if k == "proxy_stats" and env.src == PROXY:
            proxy_by_inc[env.seq >> INCARNATION_SHIFT] = env.payload
        elif k == "decision":
            decisions += 1
            dropped += int(env.payload["dropped"])
    if plan is None:
        raise RecordingError(f"{path}: no setup message from {SUPERVISOR!r} in the recording, so no run configuration")
    seq = seq_report(path, run)
    return RunLog(plan, deploy, log_metrics, finals, merge_proxy_stats(proxy_by_inc), decisions, dropped, counts, states, plans, max(lo, rec.start_ns), min(hi, rec.end_ns), skipped, seq, links)


def _apply(env, parts: list[str], log_time: int, plan, deploy: dict, log_metrics: dict, finals: dict, states: dict, plans: dict, links: dict):
    """One decoded message of a trajopt run into the log being built; returns the (maybe new) plan.
    Raises KeyError / ValueError / ConfigError ... for a message that decodes but makes no sense."""

    k = env.kind
    if k == "control":
        p = env.payload
        if p["cmd"] == "setup" and "config" in p:
            plan = RunSpec.from_dict(p["config"], expect=OneShot).schedule
        elif p["cmd"] == "start":
            deploy.setdefault("period_ms", p.get("period_ns", 0) / 1e6)
            deploy.setdefault("phases", p.get("phases"))
            deploy.setdefault("wait_for", p.get("n_agents"))
        elif p["cmd"] == "finish" and "deploy" in p:
            deploy.update(p["deploy"])
    elif k == "metrics":
        p = env.payload
        rec = iteration_record(p)
        i = int(env.src)
        log_metrics.setdefault(i, {})[p["t"]] = rec
        links.setdefault(i, {})[p["t"]] = (tuple(p["stale_gl_src"]), tuple(p["rho"]))
    elif k == "final":
        finals[int(env.src)] = env.payload
    elif k == "state":
        states.setdefault(int(env.dst), []).append((log_time, env.payload["x"]))
    elif parts[2] == "out" and k in ("consensus", "plan"):  # what i plans for itself: z_i, or FC's plan
        plans[int(env.src)] = env.payload["z"] if k == "consensus" else env.payload["x"]
    elif k == "cmd" and "x" in env.payload:
        plans[int(env.src)] = env.payload["x"]
    return plan
