"""What a deployed run leaves in its output folder: summary.json (from the recording whenever it can
give one: `swarm replay --summary` equals it), trajectories.npz, and, for a run that did not
complete, a summary of what is known and why it failed. Recording parts whose recorder was
killed are repaired first."""

from __future__ import annotations

import json
import os
import sys
from collections import Counter
from pathlib import Path

from swarm.core.config import to_jsonable
from swarm.core.errors import RecordingError, SwarmError
from swarm.core.keys import ids_text
from swarm.deploy.config import EXIT_OK, EXIT_PLAN_FAILED, EXIT_TREE_FAILED
from swarm.deploy.live import LiveRun
from swarm.recorder.iteration import stale_values
from swarm.recorder.log import RunLog, read_log
from swarm.recorder.reader import is_finished, recording_counts
from swarm.recorder.recover import recover
from swarm.recorder.seqs import seq_report
from swarm.recorder.summary import one_shot_result, summarize, summary_differences
from swarm.replay.render import render_gif
from swarm.replay.view import RunView
from swarm.run.build import build_scenario
from swarm.run.metrics import staleness_stats
from swarm.run.outputs import save_trajectories, task_outcome, write_outputs
from swarm.run.spec import RecedingHorizon

__all__ = ["deploy_facts", "end_pids_line", "finish", "mpc_verdict", "repair_recordings", "run_summary", "verdict", "write_failure", "write_oneshot", "write_receding", "write_render"]


def deploy_facts(cfg, security, tree, live: LiveRun, loss, wall_s: float, ending: dict | None = None) -> dict:
    """What summary.json says about the deployment; sent on `finish` so the recording has it too."""
    return {
        "run": cfg.run,
        "listen": cfg.listen if security is None else security.listen,
        "period_ms": cfg.period_s * 1e3,
        "period_auto": live.period_choice,  # --period-ms auto: the warm-up numbers the period came from; None otherwise
        "period_changes": list(live.period_changes),  # lock-step MPC: the period lengthened while running (swarm/deploy/adapt.py)
        "phases": cfg.phases.as_list(),
        "agents_local": cfg.agents,
        "wait_for": cfg.n_expected,
        "pids": tree.pids() | {"supervisor": os.getpid()},
        "wall_s": wall_s,
        "restarts": dict(tree.restarts),
        "rejected": dict(sorted(live.rejected.items())),  # what this supervisor dropped (metrics, decisions, states)
        "agent_loss": loss.facts(),
        "record": cfg.record,
        "cores": os.cpu_count(),  # of this machine, which runs the tree: the compute bound divides by them
        "cpu_s": cpu_by_role(tree.cpu_at_end),  # the processes' CPU when the run's work ended, the runtime's beside the agents'
        "hosts": [{"name": cfg.host_names[h], "agents": ids_text(cfg.host_ids(h))} for h in range(cfg.hosts)],  # swarm host: each with its shards
    } | ({"ending": ending} if ending else {}) | ({"secure": security.facts()} if security is not None else {})


def cpu_by_role(cpu: dict[str, float]) -> dict | None:
    """CPU seconds of the tree's processes: the agents summed, each runtime process, and the
    runtime's share of all of it (what the tree costs beyond the agents' own work)."""
    if not cpu:
        return None
    agents = round(sum(v for r, v in cpu.items() if r.startswith("agent-")), 2)
    runtime = {r: round(v, 2) for r, v in cpu.items() if not r.startswith("agent-")}
    total = agents + sum(runtime.values())
    return {"agents": agents, **runtime, "runtime_share": round(1 - agents / total, 3) if total > 0 else None}


def repair_recordings(paths: list[Path], say) -> None:
    """Every recording part whose recorder was killed gets its summary section back (swarm recover,
    in place), so the run's files read as one finished recording."""

    for p in paths:
        if p.exists() and not is_finished(p):
            tmp = p.with_name(p.name + ".recovering")
            r = recover(p, tmp)
            os.replace(tmp, p)
            say(f"repaired {p.name} (its recorder was killed): {r.messages} messages kept, torn tail of {r.bytes_lost} bytes dropped")


def end_pids_line(tree, loss, progress: bool) -> str | None:
    """The processes again at the end, only when the live view did not show them (--quiet) or they
    changed (a lost agent as lost, one back from elsewhere as remote, restarts said)."""
    back = {str(e["agent"]) for e in loss.log if e["event"] == "rejoined"}
    lost = {w: "lost" for w in loss.lost} | {w: "remote" for w in back - set(loss.lost)}
    return tree.pids_line(lost) if not progress or lost or tree.restarts else None


def verdict(s: dict) -> str:
    return f"collisions={s['collisions']} min_sep={s['min_separation']:.3f} max_goal_err={max(s['goal_errors']):.3f}"


def mpc_verdict(s: dict) -> str:
    return f"end={s.get('end')} collisions={s['collisions']} min_sep={s['min_separation']:.3f} {' '.join(task_outcome(s))} fallbacks={s['fallbacks']}"


def write_failure(out: Path, run: str, schedule, sim, live: LiveRun, deploy: dict, reason: str, detail: dict | None = None) -> Path:
    """summary.json of a run that did not complete: what is known, `success` false, and why."""

    allm = [p for m in live.metrics.values() for p in m.values()]
    mcap = out / "run.mcap"
    counts = recording_counts(mcap) if mcap.exists() else {}
    where = {"run": run, "period_ms": deploy["period_ms"]}
    if isinstance(schedule, RecedingHorizon):
        head = {"method": schedule.method, "seed": schedule.delay.seed, "scenario": schedule.scenario,
                "config": to_jsonable({"mpc": schedule, "sim": sim, "deploy": where})}
        st = live.sim_state or {}
        head["progress"] = {"step": st.get("step"), "sim_time_s": st.get("t"), "reached": st.get("reached"), "fallbacks": st.get("fallbacks")}
    else:
        head = {"method": schedule.admm.method, "seed": schedule.seed, "scenario": "circle_swap",
                "config": to_jsonable({"scenario": schedule.scenario, "admm": schedule.admm, "delay": schedule.delay, "iterations": schedule.iterations, "deploy": where})}
    summary = {
        **head,
        "success": False,
        "failure": reason,
        "failure_detail": detail or {},
        "staleness": staleness_stats(stale_values(allm), schedule.delay.max_delay),
        "messages": {
            "sent": int(sum(max((p.sent for p in m.values()), default=0) for m in live.metrics.values())),
            "recorded": int(sum(n for k, n in counts.items() if k.startswith(f"swarm/{run}/out/"))),
            "recorded_total": int(sum(counts.values())),
            "decisions": live.decisions,
            "seq": seq_report(mcap, run) if mcap.exists() else {},
        },
        "restarts": deploy["restarts"],
        "iterations_reported": {str(i): len(m) for i, m in sorted(live.metrics.items())},
        "pids": deploy["pids"],
    }
    sp = out / "summary.json"
    sp.write_text(json.dumps(to_jsonable(summary), indent=2))
    return sp


def _from_recording(read, mcap: Path, live, complete, stopped: bool):
    """The run's log read from the recording, the source of truth, so that `swarm replay
    --summary` equals summary.json; `live` if the recording cannot give a summary at all (the end
    of the run itself was lost, or a stopped run ended before its last results were recorded)."""
    try:
        log = read(mcap)
    except SwarmError as e:
        print(f"summary from live data: the recording cannot give one ({e})", file=sys.stderr)
        return live
    if not complete(log):
        why = ("the run was stopped before the recording had every process's last result" if stopped
               else "the recording lost the end of the run (a final result)")
        print(f"summary from live data: {why}", file=sys.stderr)
        return live
    return log


def run_summary(out: Path, run: str, spec, n: int, live: LiveRun, deploy: dict, recorder_restarted: bool):
    """summary.json of a run, computed by the function that recomputes it from the recording
    (swarm replay --summary), fed with the recording itself whenever it can give one; returns
    (summary, the log it came from).

    The supervisor's own subscription can miss messages the recorder got (a loaded machine,
    Zenoh dropping for a slow subscriber), and after a recorder restart the recording lacks
    what none recorded (counted: messages.seq.missing). What this supervisor received live is
    used only if the recording cannot give a summary at all."""
    mcap = out / "run.mcap"
    mine = RunLog(spec, n, run, deploy=deploy, metrics=dict(live.metrics), finals=live.finals, proxy_stats=live.proxy_stats,
                  decisions=live.decisions, dropped_decisions=live.dropped_decisions, sim_final=live.sim_final, record=deploy.get("record", "all"))
    # the file's own facts (counts, sequence tally) come from the file, for either log
    mine.counts, mine.seq = Counter(recording_counts(mcap) if mcap.exists() else {}), seq_report(mcap, run) if mcap.exists() else {}
    done = lambda r: set(r.finals) == set(live.finals) and (r.sim_final is not None or not spec.receding)
    log = _from_recording(read_log, mcap, mine, done, bool(deploy.get("ending"))) if mcap.exists() else mine
    s = summarize(log)
    if log is not mine and not recorder_restarted:
        mine.counts, mine.seq = log.counts, log.seq
        diff = summary_differences(s, summarize(mine))
        if diff:
            print(f"summary from the recording; the supervisor's live data differs in {', '.join(diff)} (messages one of them did not receive)", file=sys.stderr)
    return s, log


def write_receding(out: Path, run: str, spec, n: int, live: LiveRun, deploy: dict, recorder_restarted: bool) -> tuple[dict, list[Path], RunLog]:
    """summary.json and trajectories.npz of a receding-horizon run (the sim's final)."""
    summary, log = run_summary(out, run, spec, n, live, deploy, recorder_restarted)
    fin = live.sim_final
    sc = build_scenario(spec.schedule, n)
    sp, tp = out / "summary.json", out / "trajectories.npz"
    sp.write_text(json.dumps(summary, indent=2))
    goals = fin["goals"]
    save_trajectories(tp, fin["x"], fin["u"], sc, goals[-1], goals)
    return summary, [p for p in (out / "run.mcap", sp, tp) if p.exists()], log


def write_oneshot(out: Path, run: str, spec, n: int, live: LiveRun, deploy: dict, recorder_restarted: bool) -> tuple[dict, list[Path], RunLog]:
    """summary.json and trajectories.npz of a trajectory optimisation (the agents' final plans)."""
    _, log = run_summary(out, run, spec, n, live, deploy, recorder_restarted)
    result = one_shot_result(log)
    sp, tp = write_outputs(out, result)
    return result.summary, [p for p in (out / "run.mcap", sp, tp) if p.exists()], log


def write_render(log: RunLog, render: Path) -> Path | None:
    """The run's animation, drawn from the log the summary came from (the recording's, unless it
    could not give one); None, said why, if that log holds nothing to draw."""
    try:
        path, _ = render_gif(RunView.of_log(log), render)
    except SwarmError as e:
        print(f"no animation written: {e}", file=sys.stderr)
        return None
    return path


def finish(out: Path, run: str, spec, n: int, live: LiveRun, deploy: dict, recorder_restarted: bool, recordings: list[Path],
           render: Path | None, code: int, reason: str, say, failure_detail: dict | None = None) -> tuple[int, str, dict | None, list[Path]]:
    """Every output of a run that has ended with `code` (EXIT_OK if the tree did its part):
    (exit code, reason, summary or None, paths written). `failure_detail`: which process failed and
    how (its exception and message, or its exit and log tail), for summary.json."""

    try:
        repair_recordings(recordings, say)
    except Exception as e:  # a part that cannot be repaired is reported; the summary reads what it can
        print(f"could not repair a recording part: {type(e).__name__}: {e}", file=sys.stderr)
    receding, schedule = spec.receding, spec.schedule
    summary, paths = None, []
    if receding and live.sim_final is not None and code == EXIT_OK:
        summary, paths, log = write_receding(out, run, spec, n, live, deploy, recorder_restarted)
        if not summary["success"]:
            code, reason = EXIT_PLAN_FAILED, "run failed: " + mpc_verdict(summary)
    elif receding and code == EXIT_OK:
        code, reason = EXIT_TREE_FAILED, "the sim reported no final result"
    elif receding:  # stopped early (interrupted, a process failed): the world's verdict if the sim gave its final
        try:
            summary, paths, log = write_receding(out, run, spec, n, live, deploy, recorder_restarted)
        except RecordingError:
            summary = None
    elif not receding and live.finals and len(live.finals) == n and code == EXIT_OK:
        summary, paths, log = write_oneshot(out, run, spec, n, live, deploy, recorder_restarted)
        if not summary["success"]:
            code, reason = EXIT_PLAN_FAILED, "plan failed: " + verdict(summary)
    elif code == EXIT_OK:
        code, reason = EXIT_TREE_FAILED, f"only {len(live.finals)}/{n} agents reported a final plan"
    if summary is not None and render is not None and (gif := write_render(log, render)) is not None:
        paths.append(gif)
    mcap = out / "run.mcap"
    if summary is None:
        paths = [write_failure(out, run, schedule, spec.sim, live, deploy, reason, failure_detail)]
    if mcap.exists() and mcap not in paths:
        paths.insert(0, mcap)
    if deploy.get("hosts") and mcap.exists():  # the head recorded its agents' messages and the rest; each host its agents'
        say(f"the hosts recorded their agents' messages; one recording of the run: swarm merge {mcap} "
            + " ".join(f"<{h['name']}'s {h['name']}.mcap>" for h in deploy["hosts"]) + f" -o {out / 'merged.mcap'}")
    return code, reason or "completed", summary, paths
