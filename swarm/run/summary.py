"""summary.json, built by one function per schedule for both runtimes (docs/outputs.md).

The in-process runner (swarm/run/inproc.py) and a deployed run's log (swarm/recorder/summary.py:
the supervisor's live log, or `swarm replay --summary`'s log read from the recording) measure
different things: the engine sees every agent's copies at once (the residual against the owners'
z, the copy/owner disagreement), a deployed run sees periods, lateness, the proxy, the recording.
Each hands what it measured as `Measured` to `one_shot_summary` / `receding_summary`, which give
every summary the same fields under the same names; a field a runtime cannot measure is null
there (`RUNTIME_ONLY` lists them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm.core.config import to_jsonable
from swarm.run.metrics import staleness_stats

__all__ = ["MESSAGES", "RECEDING_MESSAGES", "RECEDING_TIMINGS", "ONE_SHOT_TIMINGS", "RUNTIME_ONLY", "Measured", "fields_of", "median", "one_shot_summary",
           "p95", "receding_summary"]

# the messages section: agent messages sent and taken in, the delay model's (proxy's) work, every
# process's rejections, what the recording holds; an MPC run adds the sim's commands and states
MESSAGES = ("sent", "received", "dropped_by_proxy", "delayed_by_proxy", "forwarded_by_proxy", "rejected", "rejected_by_reason", "rejected_by_process",
            "not_delivered", "record", "seq", "recorded", "recorded_in", "recorded_total", "decisions")
RECEDING_MESSAGES = MESSAGES + ("commands_received_by_sim", "commands_recorded", "states_sent", "states_recorded")
ONE_SHOT_TIMINGS = ("wall_s", "period_ms", "solve_ms_median", "solve_ms_p95", "compute_ms_median", "compute_ms_max", "comm_ms_median",
                    "late_iterations", "late_messages", "skipped_iterations", "iterations_per_agent", "cpu_ms_median", "cpu_ms_p99", "cores")
RECEDING_TIMINGS = ("wall_s", "period_ms", "mpc_step_ms_mean", "mpc_step_ms_median", "mpc_step_ms_p95", "mpc_step_ms", "realtime",
                    "solve_ms_median", "solve_ms_p95", "late_iterations", "late_messages", "capped_solves", "iterations_done",
                    "cpu_ms_median", "cpu_ms_p99", "cores", "compute_bound_ms_mean", "step_over_bound")
# what the sim process adds to the world's verdict (null in-process: no commands arrive late, no
# agent is lost, no message crosses a network)
SIM_PROCESS = ("late_commands", "agent_loss", "sim_messages")
# null in the other runtime: what only the in-process engine sees, and what only a deployment has
RUNTIME_ONLY = {
    "in-process": ("primal_residual_owner", "disagreement (one-shot)", "messages.delayed_by_proxy"),
    "deployed": ("timings.period_ms", "timings.compute_ms_*", "timings.cpu_ms_*", "timings.cores", "timings.compute_bound_ms_mean", "timings.step_over_bound", "timings.comm_ms_median", "timings.capped_solves", "messages.seq", "messages.recorded*",
                 "deploy", "config.deploy", "config.sim (MPC)", "late_commands", "agent_loss", "sim_messages"),
}


def median(v) -> float | None:
    return float(np.median(v)) if len(v) else None


def p95(v) -> float | None:
    return float(np.percentile(v, 95)) if len(v) else None


def fields_of(given: dict, names: tuple[str, ...]) -> dict:
    """`given` with every one of `names` (those not given: null), in that order, then the rest."""
    return {**{k: given.get(k) for k in names}, **{k: v for k, v in given.items() if k not in names}}


@dataclass
class Measured:
    """What a runtime measured of one run, besides the world's verdict: its summary's inputs."""

    primal: list  # per iteration (one-shot) or per control step (its last iteration)
    dual: list
    stale: list[int]  # every consumed message's staleness, in order
    solve_ms: list[float]
    failures: int  # local solves that failed
    messages: dict
    timings: dict
    primal_owner: list | None = None  # against the owners' current z: the engine's alone
    disagreement: list | None = None  # max |p^i_j - p^j_j|
    deploy: dict | None = None  # a deployed run's facts (swarm/deploy/outputs.py deploy_facts)
    extra: dict = field(default_factory=dict)


def _deployed(m: Measured) -> dict:
    d = m.deploy or {}
    return {"pids": dict(d.get("pids") or {}), "restarts": dict(d.get("restarts") or {})}


def one_shot_summary(plan, problem, judged: dict, m: Measured, makespan_s: float | None) -> dict:
    """A trajectory optimisation's summary: `judged` is evaluate_trajectories of the plans."""
    d = m.deploy
    config = {"scenario": plan.scenario, "admm": plan.admm, "delay": plan.delay, "iterations": plan.iterations, "goal_tol": plan.goal_tol, "geometry": problem.geometry}
    if d is not None:
        config["deploy"] = {k: d.get(k) for k in ("run", "listen", "period_ms", "period_auto", "phases", "agents_local", "wait_for", "secure", "hosts", "cpu_s")}
    s = {
        "method": plan.method,
        "seed": plan.seed,
        "scenario": problem.name,
        "config": config,
        **judged,
        "makespan_s": makespan_s,
        "primal_residual": m.primal,
        "dual_residual": m.dual,
        "primal_residual_owner": m.primal_owner,
        "disagreement": m.disagreement,
        "staleness": staleness_stats(m.stale, plan.delay.max_delay),
        "messages": fields_of(m.messages, MESSAGES),
        "solver_failures": int(m.failures),
        "timings": fields_of(m.timings, ONE_SHOT_TIMINGS),
        **_deployed(m),
        **m.extra,
    }
    return to_jsonable(s)


def receding_summary(mpc, world: dict, m: Measured) -> dict:
    """An MPC run's summary: `world` is the world's part (swarm/run/build.py world_summary: method, seed,
    scenario, config, the episode's verdict and metrics, its own timings under `timings`)."""
    w = dict(world)
    sim_t = w.pop("timings", {}) or {}
    present = [v for v in m.primal if v is not None]
    present_d = [v for v in m.dual if v is not None]
    s = {
        **w,
        **{k: w.get(k) for k in SIM_PROCESS},
        "primal_residual": m.primal,
        "dual_residual": m.dual,
        "disagreement": m.disagreement,
        "mean_primal_residual": float(np.mean(present)) if present else None,
        "mean_dual_residual": float(np.mean(present_d)) if present_d else None,
        "solver_failures": int(m.failures),
        "staleness": staleness_stats(m.stale, mpc.delay.max_delay),
        "messages": fields_of(m.messages, RECEDING_MESSAGES),
        "timings": fields_of({**sim_t, **m.timings}, RECEDING_TIMINGS),
        "deploy": None if m.deploy is None else {k: m.deploy.get(k) for k in ("run", "listen", "period_ms", "period_auto", "period_changes", "phases", "agents_local", "wait_for", "pids", "wall_s", "agent_loss", "secure", "cpu_s", "hosts")},
        **_deployed(m),
        **m.extra,
    }
    return to_jsonable(s)
