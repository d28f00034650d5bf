"""The sweep that chose the MPC collision margin (shared by every method and scenario).

Dubins circle, P_delay=0.6 (the hardest condition of the table), seeds 100-101 (disjoint
from the evaluation seeds 0-9), methods DA, FP, RB, FC, margins 0.1/0.2/0.3 m. Criterion:
most successes over all methods; ties go to the smaller margin (less conservative).

    python scripts/sweep_mpc_margin.py [--workers 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.qp_solvers import with_backend  # noqa: E402
from agent.safety import SafetyConfig
from bridge.delay import DelayConfig  # noqa: E402
from swarm.experiments.runner import run_trials  # noqa: E402
from swarm.experiments.trials import Trial, read_rows  # noqa: E402
from swarm.run.spec import RecedingHorizon  # noqa: E402

OSQP = with_backend(RecedingHorizon().solver, "osqp")  # the local-QP solver when this sweep was run

MARGINS = (0.1, 0.2, 0.3)
METHODS = ("da", "fp", "rb", "fc")
SEEDS = (100, 101)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args()
    path = ROOT / "docs" / "sweeps" / "mpc_margin.csv"
    trials = [Trial(RecedingHorizon(scenario="circle", method=m, delay=DelayConfig(0.6, 2, 0.0, s), backend="kinematic", margin=g, solver=OSQP, safety=SafetyConfig()))
              for s in SEEDS for g in MARGINS for m in METHODS]
    run_trials(trials, path, workers=a.workers, progress=lambda n, t, r: print(f"{n}/{t} {r['key']} success={r['success']}", flush=True))
    rows = read_rows(path)
    lines = ["| margin (m) | successes at P=0.6 (DA+FP+RB+FC, 2 seeds) | min separation (median, m) | makespan of successes (mean, s) |", "|---|---|---|---|"]
    best = None
    for g in MARGINS:
        sel = [r for r in rows if r["key"].endswith(f"margin={g}")]
        s = sum(int(r["success"]) for r in sel)
        mk = [r["makespan_s"] for r in sel if r["success"]]
        lines.append(f"| {g} | {s}/{len(sel)} | {np.median([r['min_separation'] for r in sel]):.3f} | {np.mean(mk) if mk else float('nan'):.2f} |")
        if best is None or s > best[1]:
            best = (g, s)
    lines.append(f"\nChosen: **margin={best[0]}**")
    (path.with_suffix(".md")).write_text("# MPC collision margin sweep\n\n" + "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
