"""The quick start with `--period-ms auto`, idle or beside CPU burners: does it hold, and is its verdict right?

Runs `swarm up --agents 8 --delay-prob 0.4 --seed S` (the README's main job, auto period) for each
seed, with `--burners B` busy-loop processes beside it, then `swarm replay --summary-out` of its
recording and compares it with the live summary.json. One CSV row per run.

    python scripts/sweep_up_auto.py --seeds 0 1 2 3 4 --burners 2 [--scenario circle] [--out docs/sweeps/up_safety.csv]

(docs/sweeps/up_auto.csv holds the rows from before the safety and period-change columns;
docs/sweeps/up_pace.csv the ones with the pace columns, `--out docs/sweeps/up_pace.csv`.)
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

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from swarm.core.transport import free_loopback_port  # noqa: E402
from swarm.deploy.period import MARGIN  # noqa: E402

FIELDS = ["scenario", "seed", "burners", "margin", "exit_code", "success", "end", "period_ms", "warmup_median_ms", "warmup_slowest_q90_ms", "late_iterations",
          "agent_iterations", "capped_solves", "beyond_d_max", "staleness_max", "collisions", "reached", "makespan_s", "wall_s", "replay_equal",
          "min_separation", "safety_interventions", "safety_brakes", "period_changes",
          # the pace (issue 27): the mean wall step, the compute bound, their ratio, the agents' CPU per iteration, the runtime's share of the CPU
          "step_ms_mean", "compute_bound_ms", "step_over_bound", "cpu_ms_median", "cpu_ms_p99", "runtime_share"]


def one(scenario: str, seed: int, burners: int, extra: list[str]) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        burn = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(burners)]
        try:
            t0 = time.monotonic()
            cmd = [sys.executable, "-m", "swarm.cli", "up", "-q", "--agents", "8", "--delay-prob", "0.4", "--seed", str(seed), "--out", str(out),
                   "--listen", f"tcp/127.0.0.1:{free_loopback_port()}", "--run", f"auto{seed}", *(["--scenario", scenario] if scenario != "circle" else []), *extra]
            rc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=3600).returncode
            wall = time.monotonic() - t0
        finally:
            for b in burn:
                b.kill()
        s = json.loads((out / "summary.json").read_text())
        again = out / "again.json"
        subprocess.run([sys.executable, "-m", "swarm.cli", "replay", str(out / "run.mcap"), "--summary-out", str(again)], cwd=REPO, capture_output=True, timeout=600)
        equal = again.exists() and json.dumps(json.loads(again.read_text()), sort_keys=True) == json.dumps(s, sort_keys=True)
        d = (s.get("config", {}).get("deploy") or {})
        pa = d.get("period_auto") or {}
        tm, st = s.get("timings", {}), s.get("staleness", {})
        n_it = (s.get("steps") or 0) * 10 * 8 if scenario != "trajopt" else 30 * 8
        return {"scenario": scenario, "seed": seed, "burners": burners, "margin": MARGIN, "exit_code": rc, "success": s.get("success"), "end": s.get("end", s.get("failure", "")),
                "period_ms": tm.get("period_ms", d.get("period_ms")), "warmup_median_ms": pa.get("median_ms"), "warmup_slowest_q90_ms": pa.get("slowest_ms"),
                "late_iterations": tm.get("late_iterations"), "agent_iterations": n_it, "capped_solves": tm.get("capped_solves"), "beyond_d_max": st.get("beyond_d_max"),
                "staleness_max": st.get("max"), "collisions": s.get("collisions"), "reached": s.get("reached"), "makespan_s": s.get("makespan_s"),
                "wall_s": round(wall, 1), "replay_equal": equal, "min_separation": s.get("min_separation"),
                "safety_interventions": (s.get("safety") or {}).get("interventions"), "safety_brakes": (s.get("safety") or {}).get("brakes"),
                "period_changes": " ".join(f"{c['from_ms']:g}->{c['to_ms']:g}@{c['step']}" for c in (s.get("deploy") or {}).get("period_changes") or []),
                "step_ms_mean": tm.get("mpc_step_ms_mean"), "compute_bound_ms": tm.get("compute_bound_ms_mean"), "step_over_bound": tm.get("step_over_bound"),
                "cpu_ms_median": tm.get("cpu_ms_median"), "cpu_ms_p99": tm.get("cpu_ms_p99"), "runtime_share": ((s.get("deploy") or {}).get("cpu_s") or {}).get("runtime_share")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--burners", type=int, default=0)
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "sweeps" / "up_auto.csv")
    a, extra = ap.parse_known_args()
    new = not a.out.exists()
    with a.out.open("a", newline="") as fh:
        w = csv.DictWriter(fh, FIELDS)
        if new:
            w.writeheader()
        for seed in a.seeds:
            row = one(a.scenario, seed, a.burners, extra)
            w.writerow(row)
            fh.flush()
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
