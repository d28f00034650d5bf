"""summary.json of a deployed run, computed from a RunLog: one function for both schedules and for
both sides of the round trip (the supervisor's live log, and `swarm replay --summary`'s log read
from the recording), so the two agree.

Keys that are deployment facts carried in a message, not recomputed: `deploy`, `pids`,
`timings.wall_s` (control `finish`), a receding-horizon run's verdict, world metrics and
`timings.mpc_step_ms_*` (`sim_final`), `messages.dropped_by_proxy` (`proxy_stats`).

`messages.record` says what the recording kept (swarm.recorder.modes). The `recorded*`,
`commands_recorded` and `states_recorded` counts are of the messages that reached the recorder:
with `viz` the recorder counted what it left out, so they mean the same as with `all`; with
`none` there was no recorder, and they (and `messages.seq`) are null.
"""

from __future__ import annotations

import json
from collections import Counter

import numpy as np

from swarm.core.config import to_jsonable
from swarm.core.errors import RecordingError
from swarm.recorder.iteration import solve_values, stale_values
from swarm.recorder.log import RunLog
from swarm.run.build import problem_of
from swarm.run.inproc import PlanResult, makespan
from swarm.run.metrics import evaluate_trajectories
from swarm.run.summary import Measured, median, one_shot_summary, p95, receding_summary

__all__ = ["not_delivered", "one_shot_result", "raw_counts", "rejections", "summarize", "summary_differences"]


def summary_differences(a, b, path: str = "") -> list[str]:
    """The dotted keys where two summaries (nested dicts, compared as JSON) differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in summary_differences(a.get(k), b.get(k), f"{path}.{k}" if path else k)]
    return [] if json.dumps(a) == json.dumps(b) else [path]


def raw_counts(counts: Counter | dict) -> Counter:
    """Only the recorded Zenoh traffic (swarm/...), not the visualisation channels derived from it."""
    return Counter({k: v for k, v in counts.items() if k.startswith("swarm/")})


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


def _messages(log: RunLog, sim_rejected: dict | None) -> dict:
    """The messages section both schedules share: what agents sent and took in, what the proxy
    forwarded, delayed and dropped, every process's rejections, the sequence tally, the recording."""
    finals, ps, counts = log.finals, log.proxy_stats, raw_counts(log.counts)
    rec = _recorded(log)
    dropped = int(ps.get("dropped", log.dropped_decisions))
    return {
        "sent": int(sum(f["sent"] for f in finals.values())),
        "received": int(sum(f["received"] for f in finals.values())),
        "dropped_by_proxy": dropped,
        "delayed_by_proxy": ps.get("delayed"),
        "forwarded_by_proxy": ps.get("forwarded"),
        **rejections(finals, ps, sim_rejected, log.seq, log.deploy.get("rejected")),
        "not_delivered": not_delivered(finals, dropped),
        "record": log.record,
        "seq": log.seq if log.record != "none" else None,
        "recorded": rec("out/"),
        "recorded_in": rec("in/"),  # the proxy's deliveries, kept as arrival headers
        "recorded_total": int(sum(counts.values())) if log.record != "none" else None,
        "decisions": log.decisions,
    }


def _recorded(log: RunLog):
    """rec(section prefix): raw messages on it that reached the recorder (None without a recorder)."""
    counts, run = raw_counts(log.counts), log.run
    if log.record == "none":
        return lambda sec: None
    return lambda sec: int(sum(c for k, c in counts.items() if k.startswith(f"swarm/{run}/{sec}")))


def summarize(log: RunLog) -> dict:
    """summary.json of a completed deployed run (docs/outputs.md); RecordingError if it did not complete."""
    return _receding(log) if log.receding else one_shot_result(log).summary


def one_shot_result(log: RunLog) -> PlanResult:
    """A completed trajectory optimisation: its summary and the agents' final plans (what executes)."""
    plan, n = log.schedule, log.n
    missing = [i for i in range(n) if i not in log.finals]
    if missing:
        raise RecordingError(f"no final plan from agents {missing}: the run did not complete, there is no summary to compute")
    problem = problem_of(plan)
    x = np.stack([log.finals[i]["x"] for i in range(n)])
    u = np.stack([log.finals[i]["u"] for i in range(n)])
    ev = evaluate_trajectories(x, u, problem.goals, problem.model.pos_idx, problem.r_min, problem.costs, plan.goal_tol)
    per_t = [[log.metrics[i][t] for i in range(n) if t in log.metrics.get(i, {})] for t in range(plan.iterations)]
    primal = [float(np.sqrt(sum(p.primal**2 for p in ps))) if ps else None for ps in per_t]
    dual = [float(np.sqrt(sum(p.dual**2 for p in ps))) if ps else None for ps in per_t]
    allm = [p for i in sorted(log.metrics) for _, p in sorted(log.metrics[i].items())]
    solve = solve_values(allm)
    d = log.deploy
    timings = {
        "wall_s": d.get("wall_s"),
        "period_ms": d.get("period_ms"),
        "solve_ms_median": median(solve),
        "solve_ms_p95": p95(solve),
        "compute_ms_median": median([p.compute_ms for p in allm]),
        "compute_ms_max": float(np.max([p.compute_ms for p in allm])) if allm else None,
        "comm_ms_median": median([p.comm_ms for p in allm]),
        "late_iterations": int(sum(int(p.late) for p in allm)),
        "late_messages": _reported_sum(log.finals, "late_messages"),  # taken in after the phase that was to use them
        "skipped_iterations": int(sum(p.skipped for p in allm)),
        "iterations_per_agent": [log.finals[i]["iterations"] for i in range(n)],
        **cpu_timings(log.metrics, d.get("cores")),
    }
    m = Measured(primal, dual, stale_values(allm), solve, int(sum(f["failures"] for f in log.finals.values())), _messages(log, None), timings, deploy=d)
    summary = one_shot_summary(plan, problem, ev, m, makespan(x, problem.goals, problem.model.pos_idx, problem.model.dt, plan.goal_tol))
    return PlanResult(summary, x, u, problem)


def cpu_timings(metrics: dict, cores: int | None, iters_per_step: int | None = None, step_ms: float | None = None) -> dict:
    """The agents' own work, from their CPU time per iteration (process CPU, all threads; not wall):
    its median and p99 (a robot with a core of its own keeps real time while the p99 is under
    dt / iterations), and for an MPC run the compute bound of a control step, the agents' CPU for
    the step's iterations summed over agents, over the cores the tree has, and the ratio of the
    step's mean wall time to it (1: the runtime costs nothing beyond the agents' work)."""
    cpu = [r.cpu_ms for m in metrics.values() for r in m.values() if r.cpu_ms is not None]
    out = {"cpu_ms_median": median(cpu), "cpu_ms_p99": float(np.percentile(cpu, 99)) if cpu else None, "cores": cores}
    if iters_per_step:
        per_step: dict[int, float] = {}
        for m in metrics.values():
            for t, r in m.items():
                if r.cpu_ms is not None:
                    per_step[t // iters_per_step] = per_step.get(t // iters_per_step, 0.0) + r.cpu_ms
        bound = float(np.mean(list(per_step.values()))) / cores if per_step and cores else None
        out["compute_bound_ms_mean"] = bound
        out["step_over_bound"] = step_ms / bound if bound and step_ms else None
    return out


def _reported_sum(finals: dict, key: str) -> int | None:
    """The sum of an optional count of the agents' finals; None when an agent does not report it
    (a recording of an older version)."""
    if not finals or not all(key in f for f in finals.values()):
        return None
    return int(sum(f[key] for f in finals.values()))


def _receding(log: RunLog) -> dict:
    """A completed MPC run: the sim's verdict and world metrics, the agents' residuals (per step:
    its last iteration), staleness and message counts."""
    fin = log.sim_final
    if fin is None:
        raise RecordingError("no sim_final message in the recording: the MPC run did not complete, there is no summary to compute")
    I = log.schedule.iters_per_step
    steps = fin["metrics"]["steps"]
    allm = [p for i in sorted(log.metrics) for _, p in sorted(log.metrics[i].items())]

    def per_step(key: str) -> list:
        out = []
        for s in range(steps):
            vals = [getattr(log.metrics[a][s * I + I - 1], key) for a in sorted(log.metrics) if s * I + I - 1 in log.metrics[a]]  # agent order: sums are exact across runtimes
            out.append(float(np.sqrt(np.sum(np.square(vals)))) if vals else None)
        return out

    primal, dual = per_step("primal"), per_step("dual")
    finals, d, run = log.finals, log.deploy, log.run
    solve = solve_values(allm)
    world = dict(fin["metrics"])
    sm = world.get("sim_messages", {})
    rec = _recorded(log)
    messages = {
        **_messages(log, dict(fin.get("rejected", {}))),
        "commands_received_by_sim": sm.get("received_cmds"),
        "commands_recorded": rec("cmd/"),
        "states_sent": sm.get("sent_states"),
        "states_recorded": rec("sim/state"),
    }
    timings = {
        "wall_s": d.get("wall_s"),
        "period_ms": d.get("period_ms"),
        "late_iterations": int(sum(f["late"] for f in finals.values())),
        "late_messages": _reported_sum(finals, "late_messages"),
        # local solves stopped at their deadline (--solve-by); None when no agent reports it
        "capped_solves": _reported_sum(finals, "capped"),
        "iterations_done": {str(i): f["iterations"] for i, f in sorted(finals.items())},
        "solve_ms_median": median(solve),
        "solve_ms_p95": p95(solve),
        **cpu_timings(log.metrics, d.get("cores"), I, (world.get("timings") or {}).get("mpc_step_ms_mean")),
    }
    m = Measured(primal, dual, stale_values(allm), solve, int(sum(f["failures"] for f in finals.values())), messages, timings, deploy=d)
    summary = receding_summary(log.schedule, world, m)
    al = d.get("agent_loss") or {}
    lives = [e for e in al.get("events", []) if isinstance(e, dict) and e.get("event") == "lost"]
    if lives:
        # a killed agent sends no final: what its lost life sent up to its last reported iteration,
        # and what the recording holds beyond every count (its unreported last iteration)
        msg = summary["messages"]
        msg["sent_by_lost_lives"] = int(sum(int(e.get("sent_reported") or 0) for e in lives))
        msg["recorded_not_reported_sent"] = msg["recorded"] - msg["sent"] - msg["sent_by_lost_lives"] if msg["recorded"] is not None else None
        # forwarded by the proxy but in no receiver's count: at most the messages in flight to a
        # dying agent (delivered after its last report, or to nobody while its token was gone)
        msg["received_by_lost_lives"] = int(sum(int(e.get("received_reported") or 0) for e in lives))
        if "forwarded" in log.proxy_stats:
            msg["forwarded_not_reported_received"] = int(log.proxy_stats["forwarded"]) - msg["received"] - msg["received_by_lost_lives"]
    summary["config"] = {**summary["config"], "sim": to_jsonable(log.spec.sim), "deploy": {"run": run, "period_ms": d.get("period_ms"), "period_auto": d.get("period_auto"), "phases": d.get("phases")}}
    ending = d.get("ending")
    if isinstance(ending, dict) and ending.get("reason"):
        # stopped before its own end (interrupted, or a process failed) after the sim's final
        # result: the world's verdict, and why the tree ended (the supervisor's, in `finish`)
        summary["success"] = False
        summary["failure"] = str(ending["reason"])
        summary["failure_detail"] = ending.get("detail") or {}
    return to_jsonable(summary)
