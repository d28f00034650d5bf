"""Wall time of one MPC step (ADMM iterations of every agent), in-process and multi-process.

In-process: swarm/mpc.py::run_mpc, the time of a step's iterations of all agents in one
process (`mpc_step_ms`). Multi-process: `swarm up` (one process per agent, proxy, recorder,
sim) in lock-step, the sim's time from publishing a step's state to the last command
(`mpc_step_ms`), for each iteration period T given; with T too short for the solves,
iterations are late (skipped) and the step does fewer than admm_iters iterations.

    python scripts/bench_mpc.py                       # circle (8 cars) and drones (10), JSON on stdout
    python scripts/bench_mpc.py --scenario circle --periods 20,40,60
    python scripts/bench_mpc.py --scenario circle --backend kinematic --periods 80,100,120 --no-in-process

CPU is measured too (time.process_time in-process; multi-process: every child process, as
getrusage(RUSAGE_CHILDREN), plus the supervisor with its embedded router): CPU seconds do
not depend on the load the way wall times do. `cpu_step_ms / cores` is the fastest step the
machine could do with every core busy (docs/mpc/bench.md). Each row carries the 1-minute
load average at its end. The machine is shared: pause other experiments while measuring
(docs/deploy.md).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from sim.scenarios.mpc import make_scenario
from swarm.core.transport import free_loopback_port
from swarm.deploy import UpConfig, run_up
from swarm.run.inproc import run_mpc
from swarm.run.spec import RecedingHorizon, RunSpec, SimOptions

DEFAULTS = {"circle": {"time_limit": 1.5, "periods": [20.0, 40.0, 60.0]}, "drones": {"time_limit": 0.45, "periods": [150.0, 300.0]}}


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _after_first_step(mcap: Path, iters: int) -> dict:
    """Late iterations and staleness of the agents' iteration metrics from step 1 on (recording)."""
    from swarm.recorder.log import read_log

    if not mcap.exists():
        return {}
    log = read_log(mcap)
    rows = [p for per in log.metrics.values() for t, p in per.items() if t >= iters]
    stale = [v for p in rows for v in p.stale_gl + p.stale_lg]
    return {"late_after_step0": int(sum(bool(p.late) for p in rows)), "skipped_after_step0": int(sum(p.skipped for p in rows)), "staleness_max_after_step0": max(stale, default=0), "staleness_mean_after_step0": float(np.mean(stale)) if stale else 0.0}


def in_process(scenario: str, time_limit: float, iters: int, backend: str) -> dict:
    c0 = time.process_time()
    r = run_mpc(RecedingHorizon(scenario=scenario, method="da", delay=DelayConfig(0.0, 2, 0.0, 0), admm_iters=iters, backend=backend, time_limit=time_limit, safety=SafetyConfig()))
    cpu = time.process_time() - c0
    t = r.summary["timings"]
    n, steps = r.u.shape[0], r.u.shape[1]
    return {
        "steps": steps, "mpc_step_ms_mean": t["mpc_step_ms_mean"], "mpc_step_ms_p95": t["mpc_step_ms_p95"], "solve_ms_median": t["solve_ms_median"],
        # the whole run's CPU (sim, rebase and task logic included) over its agent-iterations
        "cpu_ms_per_agent_iteration": 1e3 * cpu / max(n * steps * iters, 1), "cpu_step_ms": 1e3 * cpu / max(steps, 1), "load": os.getloadavg()[0],
    }


def multi_process(scenario: str, time_limit: float, iters: int, backend: str, period_ms: float) -> dict:
    mpc = RecedingHorizon(scenario=scenario, method="da", delay=DelayConfig(0.0, 2, 0.0, 0), admm_iters=iters, backend=backend, time_limit=time_limit, safety=SafetyConfig())
    n = 10 if scenario == "drones" else 8
    with tempfile.TemporaryDirectory() as tmp:
        cfg = UpConfig(spec=RunSpec(mpc, SimOptions()), run=f"bench-{scenario}-{int(period_ms)}", out=Path(tmp), agents=n, listen=f"tcp/127.0.0.1:{free_loopback_port()}", period_s=period_ms / 1e3, progress=False)
        w0, c0, k0 = time.monotonic(), time.process_time(), _children_cpu_s()
        res = run_up(cfg)
        wall = time.monotonic() - w0
        cpu_sup, cpu_children = time.process_time() - c0, _children_cpu_s() - k0
        later = _after_first_step(Path(tmp) / "run.mcap", mpc.iters_per_step)
    s = res.summary
    if s is None:
        return {"period_ms": period_ms, "error": res.reason}
    t = s["timings"]
    done = list(t["iterations_done"].values())
    return {
        "period_ms": period_ms,
        "steps": s["steps"],
        "mpc_step_ms_mean": t["mpc_step_ms_mean"],
        "mpc_step_ms_median": t["mpc_step_ms_median"],
        "mpc_step_ms_p95": t["mpc_step_ms_p95"],
        "late_iterations": t["late_iterations"],
        "iterations_done_per_step": float(np.mean(done)) / max(s["steps"], 1),
        "solve_ms_median": t["solve_ms_median"],
        "staleness_mean": s["staleness"]["mean"],
        "staleness_max": s["staleness"]["max"],
        # the first step is a cold start (the first solves from zero-input guesses take up to
        # max_iter OSQP iterations): the steps after it are what a running controller sees
        **later,
        "wall_s": wall,
        # every process of the run (agents, sim, proxy, recorder, supervisor + router), start-up
        # included: an upper bound of the CPU one step needs
        "cpu_step_ms": 1e3 * (cpu_sup + cpu_children) / max(s["steps"], 1),
        "cpu_children_s": cpu_children,
        "cpu_supervisor_s": cpu_sup,
        "load": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", choices=sorted(DEFAULTS), action="append")
    ap.add_argument("--periods", type=str, default=None, help="comma-separated iteration periods in ms (default per scenario)")
    ap.add_argument("--admm-iters", type=int, default=10)
    ap.add_argument("--backend", default="pybullet", choices=["pybullet", "kinematic"])
    ap.add_argument("--time-limit", type=float, default=None, help="sim seconds per run (default per scenario)")
    ap.add_argument("--no-in-process", action="store_true", help="multi-process runs only")
    a = ap.parse_args(argv)
    out = {"admm_iters": a.admm_iters, "backend": a.backend, "scenarios": {}}
    for sc in a.scenario or ["circle", "drones"]:
        d = DEFAULTS[sc]
        periods = [float(p) for p in a.periods.split(",")] if a.periods else d["periods"]
        tl = a.time_limit or d["time_limit"]
        row = {"time_limit_s": tl, "in_process": None if a.no_in_process else in_process(sc, tl, a.admm_iters, a.backend)}
        print(f"{sc} in-process: {row['in_process']}", file=sys.stderr, flush=True)
        row["multi_process"] = []
        base = None
        if periods:
            # a one-step run: start-up CPU (imports, setup, OSQP set-up of every process), taken
            # off the others' so that cpu_step_ms_marginal is what one more step costs
            base = multi_process(sc, make_scenario(sc).model.dt, a.admm_iters, a.backend, periods[0])
            row["one_step_run"] = base
            print(f"{sc} one-step run: {base}", file=sys.stderr, flush=True)
        for p in periods:
            m = multi_process(sc, tl, a.admm_iters, a.backend, p)
            if base is not None and "error" not in base and "error" not in m and m["steps"] > 1:
                m["cpu_step_ms_marginal"] = (m["cpu_step_ms"] * m["steps"] - base["cpu_step_ms"] * base["steps"]) / (m["steps"] - base["steps"])
            print(f"{sc} multi-process T={p:g} ms: {m}", file=sys.stderr, flush=True)
            row["multi_process"].append(m)
        out["scenarios"][sc] = row
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
