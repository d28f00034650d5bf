"""The drones with hard collision rows: does a local problem then go infeasible, as the paper
reports for FC-Opt ("infeasibility under tight inter-robot coupling", 0/5 at every delay)?

Our MPC keeps the collision rows soft (exact L1, weight 1000; docs/sweeps/mpc_soft_weight.md),
so a local QP is never infeasible, and in docs/experiments/drones every method succeeds.
This runs the same trials with `soft_collisions=None` (hard rows: an infeasible or capped
solve is a solver failure, and the robot applies its fallback) and puts them beside the
published soft rows.

    python scripts/diag/drones_hard.py --methods fc --workers 2        # 15 trials, P 0 / 0.3 / 0.6, seeds 0-4
    python scripts/diag/drones_hard.py --probe da --time-limit 4.0      # one trial's first 4 s: solver statuses

Writes docs/sweeps/drones_hard.csv (resumed by key) and docs/sweeps/drones_hard.md.
"""

from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig  # noqa: E402
from swarm.experiments.runner import run_trials  # noqa: E402
from swarm.run.inproc import run_mpc  # noqa: E402
from swarm.run.spec import RecedingHorizon  # noqa: E402

CSV = ROOT / "docs" / "sweeps" / "drones_hard.csv"
MD = ROOT / "docs" / "sweeps" / "drones_hard.md"
FIELDS = ["key", "method", "delay_prob", "seed", "success", "collisions", "min_separation", "makespan_s", "fallbacks", "solver_failures", "wall_s"]
PUBLISHED = ROOT / "docs" / "experiments" / "drones" / "trials.csv"


@dataclass(frozen=True)
class HardTrial:
    method: str
    delay_prob: float
    seed: int

    @property
    def key(self) -> str:
        return f"drones|{self.method}|{self.delay_prob}|2|{self.seed}|hard"


def run_hard(t: HardTrial) -> dict:
    cfg = RecedingHorizon(scenario="drones", method=t.method, delay=DelayConfig(t.delay_prob, 2, 0.0, t.seed), backend="kinematic", soft_collisions=None, safety=SafetyConfig())
    s = run_mpc(cfg).summary
    return {
        "key": t.key, "method": t.method, "delay_prob": t.delay_prob, "seed": t.seed, "success": int(s["success"]),
        "collisions": s["collisions"], "min_separation": round(s["min_separation"], 3), "makespan_s": s["makespan_s"],
        "fallbacks": s["fallbacks"], "solver_failures": s["solver_failures"], "wall_s": round(s["timings"]["wall_s"], 1),
    }


def probe(method: str, time_limit: float, soft: float | None) -> None:
    """One zero-delay trial (seed 0) cut at `time_limit` s of sim time: every local solve's status."""
    import collections
    import time

    import numpy as np

    import agent.local_qp as lq

    iters, status = [], collections.Counter()
    solve = lq.LocalQP.solve

    def counted(self, warm=None):
        r = solve(self, warm)
        iters.append(r.iterations)
        status[r.status] += 1
        return r

    lq.LocalQP.solve = counted
    t0 = time.time()
    s = run_mpc(RecedingHorizon(scenario="drones", method=method, delay=DelayConfig(0.0, 2, 0.0, 0), backend="kinematic", soft_collisions=soft, time_limit=time_limit, safety=SafetyConfig())).summary
    it = np.array(iters)
    print(f"{method} {'hard' if soft is None else f'soft {soft:g}'} rows, first {time_limit:g} s: {len(it)} solves, OSQP iterations median {np.median(it):.0f}"
          f" p90 {np.percentile(it, 90):.0f}, statuses {dict(status)}; fallbacks {s['fallbacks']}, solver failures {s['solver_failures']},"
          f" collisions {s['collisions']}; {time.time() - t0:.0f} s wall")


def write_md(rows: list[dict]) -> None:
    soft = {(r["method"], float(r["delay_prob"]), int(r["seed"])): r for r in csv.DictReader(open(PUBLISHED))}
    lines = [
        "# Drones with hard collision rows",
        "",
        "`python scripts/diag/drones_hard.py` (this file is written by it): the drones experiment's trials with",
        "`soft_collisions=None`, beside the published rows (soft, weight 1000, docs/experiments/drones). A solver",
        "failure is an infeasible or capped local solve; the robot then applies its fallback.",
        "",
        "| method | P | successes hard (soft) | collisions hard | solver failures hard, per trial (soft) | fallbacks hard (soft) | min separation hard (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple[str, float], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["method"], float(r["delay_prob"])), []).append(r)
    for (m, p), g in sorted(groups.items()):
        g = sorted(g, key=lambda r: int(r["seed"]))
        sf = [soft.get((m, p, int(r["seed"]))) for r in g]
        ok_s = sum(int(x["success"]) for x in sf if x)
        lines.append(
            f"| {m.upper()} | {p} | {sum(int(r['success']) for r in g)}/{len(g)} ({ok_s}/{sum(1 for x in sf if x)}) "
            f"| {sum(int(r['collisions']) > 0 for r in g)} "
            f"| {', '.join(r['solver_failures'] for r in g)} ({', '.join(x['solver_failures'] if x else '-' for x in sf)}) "
            f"| {', '.join(r['fallbacks'] for r in g)} ({', '.join(x['fallbacks'] if x else '-' for x in sf)}) "
            f"| {min(float(r['min_separation']) for r in g):.3f} |"
        )
    lines.append("")
    MD.write_text("\n".join(lines))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", nargs="+", default=["fc"])
    ap.add_argument("--delay-probs", type=float, nargs="+", default=[0.0, 0.3, 0.6])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--probe", metavar="METHOD", help="only print the solver statuses of one cut trial (with --time-limit)")
    ap.add_argument("--time-limit", type=float, default=4.0)
    ap.add_argument("--soft", type=float, default=None, help="with --probe: soft rows of this weight instead of hard")
    a = ap.parse_args()
    if a.probe:
        probe(a.probe, a.time_limit, a.soft)
        return 0
    trials = [HardTrial(m, p, s) for m in a.methods for p in a.delay_probs for s in a.seeds]
    run_trials(trials, CSV, workers=a.workers, fn=run_hard, fields=FIELDS, progress=lambda n, total, r: print(f"{n}/{total} {r}", flush=True))
    write_md(list(csv.DictReader(open(CSV))))
    print(f"wrote {CSV.relative_to(ROOT)} and {MD.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
