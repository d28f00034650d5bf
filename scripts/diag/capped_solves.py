"""Do capped (time-bounded) local solves by themselves change the MPC outcome?

The deployed default bounds every local solve at 0.65 T (`swarm up --solve-by`). When the
machine is slow, many solves are capped, and the runs that failed with the bound had more
capped solves. That could be the timing or the inexact steps. This script takes the timing
away. It runs the quick start's configuration in-process (8 cars, DA, P_delay 0.4, d_max 2,
the paper's delay model on a virtual clock, no overruns). Every local solve gets a fixed
wall-time budget, the same mechanism as the deployed deadline (LocalQP.deadline, OSQP
time_limit). It counts the capped solves and reports the outcome beside the unbounded
in-process rows of docs/sweeps/up_period.csv.

    python scripts/diag/capped_solves.py                       # budgets 15 and 30 ms, seeds 0-4
    python scripts/diag/capped_solves.py --budgets-ms 10 --seeds 0 1

Writes docs/sweeps/capped_solves.csv (resumed by key) and docs/sweeps/capped_solves.md. The
budget is wall time, so the fraction of solves capped depends on the machine's load. It is
measured and reported with each row.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from swarm.experiments.runner import run_trials  # noqa: E402

CSV = ROOT / "docs" / "sweeps" / "capped_solves.csv"
MD = ROOT / "docs" / "sweeps" / "capped_solves.md"
UNBOUNDED = ROOT / "docs" / "sweeps" / "up_period.csv"
FIELDS = ["key", "budget_ms", "seed", "success", "end", "makespan_s", "steps", "min_separation", "fallbacks", "solves", "capped", "capped_fraction", "wall_s"]
P_DELAY, D_MAX = 0.4, 2


@dataclass(frozen=True)
class BudgetRun:
    budget_ms: float
    seed: int

    @property
    def key(self) -> str:
        return f"budget-{self.budget_ms:g}-{self.seed}"


def run_one(t: BudgetRun) -> dict:
    from agent.local_qp import LocalQP
    from agent.safety import SafetyConfig
    from bridge.delay import DelayConfig
    from swarm.run.inproc import run_mpc
    from swarm.run.spec import RecedingHorizon

    counts = {"solves": 0, "capped": 0}
    solve = LocalQP.solve

    def bounded(self, warm=None):
        self.deadline = time.perf_counter() + t.budget_ms / 1e3
        res = solve(self, warm)
        counts["solves"] += 1
        counts["capped"] += int(res.capped)
        return res

    LocalQP.solve = bounded
    try:
        t0 = time.time()
        r = run_mpc(RecedingHorizon(scenario="circle", method="da", delay=DelayConfig(delay_prob=P_DELAY, max_delay=D_MAX, seed=t.seed), safety=SafetyConfig()))
    finally:
        LocalQP.solve = solve
    s = r.summary
    return {
        "key": t.key, "budget_ms": f"{t.budget_ms:g}", "seed": t.seed, "success": s["success"],
        "end": "done" if s["success"] else "collision" if s["collisions"] else "time limit",
        "makespan_s": s["makespan_s"], "steps": len(s["primal_residual"]), "min_separation": round(s["min_separation"], 3),
        "fallbacks": s["fallbacks"], "solves": counts["solves"], "capped": counts["capped"],
        "capped_fraction": round(counts["capped"] / counts["solves"], 4) if counts["solves"] else "", "wall_s": round(time.time() - t0, 1),
    }


def write_md(rows: list[dict], unbounded: list[dict]) -> None:
    lines = [
        "# Capped local solves without the timing: the quick start's configuration in-process",
        "",
        "`python scripts/diag/capped_solves.py` (this file is written by it). 8 Dubins cars, DA-ADMM, P_delay"
        f" {P_DELAY}, d_max {D_MAX}, in-process (`run_mpc`: the paper's delay model on a virtual clock, no overruns). Every"
        " local solve has a fixed wall-time budget, and OSQP stops at it with its current iterate. This is the mechanism"
        " of `swarm up --solve-by`, without the timing. The unbounded rows are the in-process rows of up_period.csv.",
        "",
        "| budget per solve | seed | result | makespan (s) | min sep (m) | fallbacks | solves capped | wall (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(unbounded, key=lambda r: int(r["seed"])):
        res = "SUCCESS" if r["success"] == "True" else f"FAILURE ({r['end']})"
        mk = f"{float(r['makespan_s']):.3f}" if r["makespan_s"] else "-"
        lines.append(f"| none | {r['seed']} | {res} | {mk} | {r['min_separation']} | {r['fallbacks']} | 0 | {r['wall_s']} |")
    for r in sorted(rows, key=lambda r: (-float(r["budget_ms"]), int(r["seed"]))):
        res = "SUCCESS" if r["success"] == "True" else f"FAILURE ({r['end']})"
        mk = f"{float(r['makespan_s']):.3f}" if r["makespan_s"] else "-"
        cap = f"{r['capped']} of {r['solves']} ({100 * float(r['capped_fraction']):.1f} %)"
        lines.append(f"| {r['budget_ms']} ms | {r['seed']} | {res} | {mk} | {r['min_separation']} | {r['fallbacks']} | {cap} | {r['wall_s']} |")
    lines.append("")
    MD.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budgets-ms", type=float, nargs="+", default=[30.0, 15.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    runs = [BudgetRun(b, s) for b in a.budgets_ms for s in a.seeds]
    show = ("success", "end", "capped_fraction", "wall_s")
    run_trials(runs, CSV, workers=a.workers, fn=run_one, fields=FIELDS, progress=lambda n, total, r: print(r["key"], {k: r[k] for k in show}, flush=True))
    with CSV.open(newline="") as f:
        rows = list(csv.DictReader(f))
    with UNBOUNDED.open(newline="") as f:
        unbounded = [r for r in csv.DictReader(f) if r["runtime"] == "in-process"]
    write_md(rows, unbounded)
    print(f"wrote {CSV.relative_to(ROOT)} and {MD.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
