"""Wall time of one MPC step (ADMM iterations of every agent), in-process and multi-process.

In-process: swarm/mpc.py::run_mpc, the time of a step's iterations of all agents in one
process (`mpc_step_ms`). Multi-process: `swarm up` (one process per agent, proxy, recorder,
sim) in lock-step, the sim's time from publishing a step's state to the last command
(`mpc_step_ms`), for each iteration period T given; with T too short for the solves,
iterations are late (skipped) and the step does fewer than admm_iters iterations.

    python scripts/bench_mpc.py                       # circle (8 cars) and drones (10), JSON on stdout
    python scripts/bench_mpc.py --scenario circle --periods 20,40,60

The machine is shared: pause other experiments while measuring (docs/deploy.md).
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bridge.delay import DelayConfig
from swarm.mpc import MPCConfig, run_mpc
from swarm.runconfig import SimOptions
from swarm.up import UpConfig, run_up

DEFAULTS = {"circle": {"time_limit": 1.5, "periods": [20.0, 40.0, 60.0]}, "drones": {"time_limit": 0.45, "periods": [150.0, 300.0]}}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def in_process(scenario: str, time_limit: float, iters: int, backend: str) -> dict:
    r = run_mpc(MPCConfig(scenario=scenario, method="da", delay=DelayConfig(0.0, 2, 0.0, 0), admm_iters=iters, backend=backend, time_limit=time_limit))
    t = r.summary["timings"]
    return {"steps": r.u.shape[1], "mpc_step_ms_mean": t["mpc_step_ms_mean"], "mpc_step_ms_p95": t["mpc_step_ms_p95"], "solve_ms_median": t["solve_ms_median"]}


def multi_process(scenario: str, time_limit: float, iters: int, backend: str, period_ms: float) -> dict:
    mpc = MPCConfig(scenario=scenario, method="da", delay=DelayConfig(0.0, 2, 0.0, 0), admm_iters=iters, backend=backend, time_limit=time_limit)
    n = 10 if scenario == "drones" else 8
    with tempfile.TemporaryDirectory() as tmp:
        cfg = UpConfig(plan=None, mpc=mpc, sim=SimOptions(), run=f"bench-{scenario}-{int(period_ms)}", out=Path(tmp), agents=n, listen=f"tcp/127.0.0.1:{_port()}", period_s=period_ms / 1e3, progress=False)
        w0 = time.monotonic()
        res = run_up(cfg)
        wall = time.monotonic() - w0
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
        "wall_s": wall,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", choices=sorted(DEFAULTS), action="append")
    ap.add_argument("--periods", type=str, default=None, help="comma-separated iteration periods in ms (default per scenario)")
    ap.add_argument("--admm-iters", type=int, default=10)
    ap.add_argument("--backend", default="pybullet", choices=["pybullet", "kinematic"])
    a = ap.parse_args(argv)
    out = {"admm_iters": a.admm_iters, "backend": a.backend, "scenarios": {}}
    for sc in a.scenario or ["circle", "drones"]:
        d = DEFAULTS[sc]
        periods = [float(p) for p in a.periods.split(",")] if a.periods else d["periods"]
        row = {"time_limit_s": d["time_limit"], "in_process": in_process(sc, d["time_limit"], a.admm_iters, a.backend)}
        print(f"{sc} in-process: {row['in_process']}", file=sys.stderr, flush=True)
        row["multi_process"] = []
        for p in periods:
            m = multi_process(sc, d["time_limit"], a.admm_iters, a.backend, p)
            print(f"{sc} multi-process T={p:g} ms: {m}", file=sys.stderr, flush=True)
            row["multi_process"].append(m)
        out["scenarios"][sc] = row
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
