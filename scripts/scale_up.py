"""Scale on this machine, lock-step, one host: N = 8, 16, 32 agents deployed (`swarm up`), each
compared with the in-process run of the same spec, and what the runtime's message path costs
per agent-iteration (the proxy's and the supervisor-with-router's CPU, from summary.json's
deploy.cpu_s): each size is run twice, short and long, and the extra CPU of the long run over its
extra agent-iterations is the path's marginal cost (start-up and shutdown cancel out).

    python scripts/scale_up.py [--sizes 8 16 32] [--out docs/sweeps/scale_up.csv]

Trajopt: zero delay, 3 iterations, horizon 12, --period-ms auto (all-to-all neighbourhoods: the
cost is compared, to 1e-6). MPC: the circle, zero delay, 2 ADMM iterations per step, 0.3 s of sim
time (1.2 s long), kinematic backend, a fixed period of 60 ms per agent, solves uncut
(trajectories compared, to 1e-6). Trajopt's long run has 9 iterations.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from agent.admm import ADMMConfig  # noqa: E402
from agent.safety import SafetyConfig  # noqa: E402
from bridge.delay import DelayConfig  # noqa: E402
from sim.scenarios.trajopt import CircleSwapConfig  # noqa: E402
from swarm.core.transport import free_loopback_port  # noqa: E402
from swarm.run.inproc import run_mpc, run_plan  # noqa: E402
from swarm.run.shared import SHARED  # noqa: E402
from swarm.run.spec import OneShot, RecedingHorizon  # noqa: E402

FIELDS = ["kind", "agents", "exit_code", "equal", "max_error", "period_ms", "agent_iterations", "agent_messages", "late_iterations", "wall_s",
          "proxy_cpu_s", "supervisor_router_cpu_s", "recorder_cpu_s", "agents_cpu_s", "proxy_router_ms_per_agent_iteration", "proxy_router_us_per_message"]


def _up(args: list[str], out: Path) -> tuple[int, dict, float]:
    t0 = time.monotonic()
    rc = subprocess.run([sys.executable, "-m", "swarm.cli", "up", "-q", "--out", str(out), "--listen", f"tcp/127.0.0.1:{free_loopback_port()}", *args],
                        cwd=REPO, capture_output=True, text=True, timeout=7200).returncode
    return rc, json.loads((out / "summary.json").read_text()), time.monotonic() - t0


def one(kind: str, n: int, long: bool = False) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        if kind == "trajopt":
            iters = 9 if long else 3
            rc, s, wall = _up(["--scenario", "trajopt", "--agents", str(n), "--iterations", str(iters), "--horizon", "12", "--period-ms", "auto"], out)
            sc = CircleSwapConfig(**{**SHARED.scenario_kwargs(), "n_agents": n, "K": 12})
            ref = run_plan(OneShot(scenario=sc, admm=ADMMConfig(**{**SHARED.admm_kwargs(), "d_max": 0, "r_min": sc.r_min}), delay=DelayConfig(), iterations=iters))
            err = abs(s["cost"] - ref.summary["cost"])
            equal = err <= 1e-6 * max(1.0, abs(ref.summary["cost"]))
            its = iters * n
        else:
            t_limit = 1.2 if long else 0.3
            rc, s, wall = _up(["--scenario", "circle", "--agents", str(n), "--backend", "kinematic", "--admm-iters", "2", "--time-limit", str(t_limit),
                               "--period-ms", str(60 * n), "--fixed-period", "--solve-by", "off"], out)
            ref = run_mpc(RecedingHorizon(scenario="circle", n_agents=n, method="da", delay=DelayConfig(), admm_iters=2, backend="kinematic", time_limit=t_limit,
                                          safety=SafetyConfig(enabled=True)))
            tr = np.load(out / "trajectories.npz")
            err = float(max(np.abs(tr["x"] - ref.x).max(), np.abs(tr["u"] - ref.u).max())) if tr["x"].shape == ref.x.shape else float("inf")
            equal = err <= 1e-6
            its = (s.get("steps") or 0) * 2 * n
        cpu = (s.get("deploy") or (s.get("config") or {}).get("deploy") or {}).get("cpu_s") or {}
        msgs = (s.get("messages") or {}).get("sent") or 0
        path_cpu = (cpu.get("proxy") or 0.0) + (cpu.get("supervisor") or 0.0)
        tm = s.get("timings") or {}
        return {"kind": kind + ("-long" if long else ""), "agents": n, "exit_code": rc, "equal": equal, "max_error": err, "period_ms": tm.get("period_ms"), "agent_iterations": its,
                "agent_messages": msgs, "late_iterations": tm.get("late_iterations"), "wall_s": round(wall, 1), "proxy_cpu_s": cpu.get("proxy"),
                "supervisor_router_cpu_s": cpu.get("supervisor"), "recorder_cpu_s": cpu.get("recorder"), "agents_cpu_s": cpu.get("agents"),
                "proxy_router_ms_per_agent_iteration": round(1e3 * path_cpu / its, 3) if its else None,
                "proxy_router_us_per_message": round(1e6 * path_cpu / msgs, 1) if msgs else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--kinds", nargs="+", default=["mpc", "trajopt"])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "sweeps" / "scale_up.csv")
    a = ap.parse_args()
    new = not a.out.exists()
    with a.out.open("a", newline="") as fh:
        w = csv.DictWriter(fh, FIELDS)
        if new:
            w.writeheader()
        for kind in a.kinds:
            for n in a.sizes:
                short, long = one(kind, n), one(kind, n, long=True)
                # the message path's own cost: the extra CPU of the longer run over its extra
                # agent-iterations and messages (start-up, warm-up and shutdown cancel out)
                d_its, d_msgs = long["agent_iterations"] - short["agent_iterations"], long["agent_messages"] - short["agent_messages"]
                d_cpu = sum((long[k] or 0.0) - (short[k] or 0.0) for k in ("proxy_cpu_s", "supervisor_router_cpu_s"))
                marginal = {"kind": kind + "-marginal", "agents": n, "equal": short["equal"] and long["equal"], "agent_iterations": d_its, "agent_messages": d_msgs,
                            "proxy_router_ms_per_agent_iteration": round(1e3 * d_cpu / d_its, 3) if d_its else None,
                            "proxy_router_us_per_message": round(1e6 * d_cpu / d_msgs, 1) if d_msgs else None}
                for row in (short, long, marginal):
                    w.writerow(row)
                    print(json.dumps(row), flush=True)
                fh.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
