"""The summary of a deployed MPC run (sim process + agents), computed from the messages the run produced.

`MpcLog` is what the recording says about a receding-horizon run: the setup, every `sim/state`,
every `cmd`, the agents' per-iteration metrics and finals, the sim's `sim_final`, the proxy's
stats and the supervisor's `finish` facts. `mpc_summary(log)` turns it into summary.json with
the keys and the arithmetic of `swarm/deploy/outputs.py::receding_summary`, so `swarm replay --summary`
on an MPC recording equals the live file. Keys that are deployment facts carried in a message,
not recomputed: `deploy`, `pids`, `timings.wall_s` (control `finish`), the sim's verdict and
metrics and `timings.mpc_step_ms_*` (`sim_final`), `messages.dropped_by_proxy` (`proxy_stats`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm.core.config import to_jsonable
from swarm.core.errors import ConfigError, MessageError, RecordingError
from swarm.core.keys import PROXY, SIM, control_key
from swarm.core.wire import decode
from swarm.recorder.iteration import IterationRecord, iteration_record, solve_values, stale_values
from swarm.recorder.reader import open_recording
from swarm.recorder.seqs import INCARNATION_SHIFT, seq_report
from swarm.recorder.summary import merge_proxy_stats, not_delivered, rejections
from swarm.run.build import build_scenario
from swarm.run.metrics import staleness_stats
from swarm.run.spec import RecedingHorizon, RunSpec, is_receding

__all__ = ["MpcLog", "mpc_summary", "mpclog_from_recording", "is_mpc_recording", "setup_of_recording"]


@dataclass
class MpcLog:
    mpc: object  # swarm.run.spec.RecedingHorizon (n_agents as run)
    sim: object  # swarm.run.spec.SimOptions
    n: int
    run: str
    deploy: dict = field(default_factory=dict)  # the supervisor's `finish` facts (+ start's period)
    metrics: dict[int, dict[int, IterationRecord]] = field(default_factory=dict)  # agent -> t -> record, agents in arrival order
    finals: dict[int, dict] = field(default_factory=dict)
    proxy_stats: dict = field(default_factory=dict)
    decisions: int = 0
    dropped_decisions: int = 0
    sim_final: dict | None = None
    states: list[tuple[int, dict]] = field(default_factory=list)  # (log ns, sim/state payload) in log order
    cmds: list[tuple[int, int, dict]] = field(default_factory=list)  # (log ns, robot, cmd payload)
    counts: Counter = field(default_factory=Counter)  # recorded messages per raw topic (whole file)
    skipped: Counter = field(default_factory=Counter)  # messages not used, by reason (bad / hostile ones)
    seq: dict = field(default_factory=dict)  # swarm.recorder.seqs.seq_report of the recording
    start_ns: int = 0
    end_ns: int = 0

    @property
    def scenario(self):
        """The scenario as the sim built it (same name, robot count and seed)."""

        return build_scenario(self.mpc, self.n)


def setup_of_recording(rec) -> dict | None:
    """The config of the first valid setup control message, or None."""

    key = control_key(rec.run)
    for m in rec.messages(topics=[key]):
        try:
            env = decode(m.data, run=rec.run, key=m.topic)
        except MessageError:
            continue
        p = env.payload
        if p.get("cmd") == "setup" and isinstance(p.get("config"), dict):
            return {"config": p["config"], "n_agents": p.get("n_agents")}
    return None


def is_mpc_recording(rec) -> bool:
    s = setup_of_recording(rec)
    return s is not None and is_receding(s["config"])


def _wanted(parts: list[str]) -> bool:
    # agent-to-agent traffic (copies, consensus, what was received) is counted, never decoded
    return len(parts) >= 3 and parts[2] in ("control", "metrics", "decision", "sim", "cmd")


def mpclog_from_recording(path: Path, start_ns: int | None = None, end_ns: int | None = None) -> MpcLog:
    """The supervisor's view of an MPC run from its MCAP alone. With a window, only states, commands
    and metrics logged in [start_ns, end_ns) count; setup, finals and the end facts are read wherever."""

    rec = open_recording(path)
    run = rec.run
    setup = setup_of_recording(rec)
    if setup is None:
        raise RecordingError(f"{path}: no setup message from the supervisor in the recording, so no run configuration")
    try:
        spec = RunSpec.from_dict(setup["config"], expect=RecedingHorizon)
        mpc, sim = spec.schedule, spec.sim
    except ConfigError as e:
        raise RecordingError(f"{path}: the setup message is not an MPC configuration ({e})") from None
    n = setup["n_agents"] if isinstance(setup["n_agents"], int) and setup["n_agents"] >= 1 else mpc.n_agents
    from dataclasses import replace

    mpc = replace(mpc, n_agents=n)
    log = MpcLog(mpc, sim, n, run, deploy={"run": run, "listen": rec.metadata.get("connect")})
    # the supervisor counts per topic from the summary section of the finished file
    log.counts = Counter({c.topic: c.count for c in rec.channels if c.topic.startswith("swarm/")})
    lo = start_ns if start_ns is not None else -1
    hi = end_ns if end_ns is not None else 1 << 63
    topics = [c.topic for c in rec.channels if c.fmt == "envelope" and _wanted(c.topic.split("/"))]
    proxy_by_inc: dict[int, dict] = {}
    for m in rec.messages(topics=topics):
        parts = m.topic.split("/")
        try:
            env = decode(m.data, run=run, key=m.topic)
        except MessageError as e:
            log.skipped[e.reason] += 1  # recorded as sent; the live receivers dropped it too
            continue
        inside = lo <= m.log_time < hi
        k, p = env.kind, env.payload
        try:
            if k == "control":
                if p["cmd"] == "start":
                    log.deploy.setdefault("period_ms", p.get("period_ns", 0) / 1e6)
                    log.deploy.setdefault("phases", p.get("phases"))
                elif p["cmd"] == "finish" and isinstance(p.get("deploy"), dict):
                    log.deploy.update(p["deploy"])
            elif k == "decision":
                log.decisions += 1
                log.dropped_decisions += int(p["dropped"])
            elif k == "state" and parts[2] == "sim":
                if env.src != SIM or p["x"].ndim != 2 or p["x"].shape[0] != n:
                    raise ValueError(f"state x of shape {p['x'].shape}, {n} robots")
                if inside:
                    log.states.append((m.log_time, p))
            elif k == "cmd":
                i = int(env.src)
                if not 0 <= i < n:
                    raise ValueError(f"cmd from robot {i}, robots are 0..{n - 1}")
                if inside:
                    log.cmds.append((m.log_time, i, p))
            elif k == "metrics":
                i = int(env.src)
                if inside:
                    log.metrics.setdefault(i, {})[p["t"]] = iteration_record(p)
            elif k == "final":
                log.finals[int(env.src)] = p
            elif k == "proxy_stats" and env.src == PROXY:
                proxy_by_inc[env.seq >> INCARNATION_SHIFT] = p
            elif k == "sim_final" and env.src == SIM:
                m_ = p["metrics"]
                if not isinstance(m_.get("steps"), int) or not isinstance(m_.get("config"), dict):
                    raise ValueError("sim_final metrics without steps / config")
                log.sim_final = p
        except (KeyError, ValueError, TypeError, IndexError, AttributeError):
            log.skipped[f"bad_{k}"] += 1  # decodes, but does not make sense for this run
            continue
    log.start_ns, log.end_ns = max(lo, rec.start_ns), min(hi, rec.end_ns)
    log.proxy_stats = merge_proxy_stats(proxy_by_inc)
    log.seq = seq_report(path, run)
    return log


def _fget(d: dict, key: str, default=None):
    v = d.get(key, default) if isinstance(d, dict) else default
    return v


def mpc_summary(log: MpcLog) -> dict:
    """summary.json of a completed MPC run: the sim's verdict and metrics, the agents' residuals,
    staleness and message counts, exactly as the supervisor writes it."""

    fin = log.sim_final
    if fin is None:
        raise RecordingError("no sim_final message in the recording: the MPC run did not complete, there is no summary to compute")
    I = log.mpc.iters_per_step
    steps = fin["metrics"]["steps"]
    allm = [p for i in sorted(log.metrics) for _, p in sorted(log.metrics[i].items())]

    def per_step(key: str) -> list:
        out = []
        for s in range(steps):
            vals = [getattr(log.metrics[a][s * I + I - 1], key) for a in sorted(log.metrics) if s * I + I - 1 in log.metrics[a]]  # agent order: sums are exact across runtimes
            out.append(float(np.sqrt(np.sum(np.square(vals)))) if vals else None)
        return out

    primal, dual = per_step("primal"), per_step("dual")
    counts = log.counts
    run = log.run
    rec = lambda sec: int(sum(c for k, c in counts.items() if k.startswith(f"swarm/{run}/{sec}")))  # noqa: E731
    finals = log.finals
    ps = log.proxy_stats
    rej = rejections(finals, ps, dict(fin.get("rejected", {})), log.seq, log.deploy.get("rejected"))
    solve = solve_values(allm)
    m = dict(fin["metrics"])
    sim_t = m.pop("timings", {})
    sm = m.get("sim_messages", {})
    d = log.deploy
    summary = {
        **m,
        "primal_residual": primal,
        "dual_residual": dual,
        "mean_primal_residual": float(np.mean([v for v in primal if v is not None])) if any(v is not None for v in primal) else None,
        "mean_dual_residual": float(np.mean([v for v in dual if v is not None])) if any(v is not None for v in dual) else None,
        "solver_failures": int(sum(f["failures"] for f in finals.values())),
        "staleness": staleness_stats(stale_values(allm)),
        "messages": {
            "sent": int(sum(f["sent"] for f in finals.values())),
            "received": int(sum(f["received"] for f in finals.values())),
            "dropped_by_proxy": int(ps.get("dropped", 0)),
            **rej,
            "not_delivered": not_delivered(finals, int(ps.get("dropped", log.dropped_decisions))),
            "seq": log.seq,
            "recorded": rec("out/"),
            "recorded_total": int(sum(c for k, c in counts.items() if k.startswith("swarm/"))),
            "commands_received_by_sim": sm.get("received_cmds"),
            "commands_recorded": rec("cmd/"),
            "states_sent": sm.get("sent_states"),
            "states_recorded": rec("sim/state"),
            "decisions": log.decisions,
        },
        "timings": {
            **sim_t,
            "wall_s": d.get("wall_s"),
            "period_ms": d.get("period_ms"),
            "late_iterations": int(sum(f["late"] for f in finals.values())),
            # local solves stopped at their deadline (--solve-by); None when no agent reports it
            "capped_solves": int(sum(f["capped"] for f in finals.values())) if finals and all("capped" in f for f in finals.values()) else None,
            "iterations_done": {str(i): f["iterations"] for i, f in sorted(finals.items())},
            "solve_ms_median": float(np.median(solve)) if solve else None,
        },
        "deploy": {k: d.get(k) for k in ("run", "listen", "period_ms", "phases", "agents_local", "wait_for", "pids", "wall_s", "agent_loss", "secure")},
        "pids": dict(d.get("pids") or {}),
        "restarts": dict(d.get("restarts") or {}),
    }
    al = d.get("agent_loss") or {}
    lives = [e for e in al.get("events", []) if isinstance(e, dict) and e.get("event") == "lost"]
    if lives:
        # a killed agent sends no final: what its lost life sent up to its last reported iteration,
        # and what the recording holds beyond every count (its unreported last iteration)
        msg = summary["messages"]
        msg["sent_by_lost_lives"] = int(sum(int(e.get("sent_reported") or 0) for e in lives))
        msg["recorded_not_reported_sent"] = msg["recorded"] - msg["sent"] - msg["sent_by_lost_lives"]
        # forwarded by the proxy but in no receiver's count: at most the messages in flight to a
        # dying agent (delivered after its last report, or to nobody while its token was gone)
        msg["received_by_lost_lives"] = int(sum(int(e.get("received_reported") or 0) for e in lives))
        if "forwarded" in ps:
            msg["forwarded_not_reported_received"] = int(ps["forwarded"]) - msg["received"] - msg["received_by_lost_lives"]
    summary["config"] = {**summary["config"], "sim": to_jsonable(log.sim), "deploy": {"run": run, "period_ms": d.get("period_ms"), "phases": d.get("phases")}}
    return to_jsonable(summary)
