"""Does the accuracy of the local solves decide a delayed trajopt run? The trajopt grid moved when
the default solver went from OSQP at eps 1e-3 to the hybrid (capped OSQP, PIQP to convergence):
LB-ADMM at d_max 2 lost most of its successes. This runs the same trials with the solver's
accuracy as the only change: OSQP at the old default (eps 1e-3), OSQP tight (eps 1e-5), PIQP.

    python scripts/diag/solver_accuracy.py [--methods lb da] [--delay-prob 0.4] [--seeds 20] [--workers 2]

Rows go to docs/sweeps/solver_accuracy.csv (resumable by key; the tag names the solver setting).
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from agent.qp_solvers import OsqpSettings, SolverConfig  # noqa: E402
from bridge.delay import DelayConfig  # noqa: E402
from swarm.experiments.runner import run_trials  # noqa: E402
from swarm.experiments.trials import Trial  # noqa: E402
from swarm.run.shared import SHARED  # noqa: E402
from swarm.run.spec import OneShot  # noqa: E402

SETTINGS = {
    "osqp-eps1e-3": SolverConfig("osqp"),
    "osqp-eps1e-5": SolverConfig("osqp", osqp=OsqpSettings(eps_abs=1e-5, eps_rel=1e-5)),
    "piqp": SolverConfig("piqp"),
    "hybrid": SolverConfig("hybrid"),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--methods", nargs="+", default=["lb", "da"])
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--delay-prob", type=float, default=0.4)
    ap.add_argument("--max-delay", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "sweeps" / "solver_accuracy.csv")
    a = ap.parse_args()
    sc = SHARED.scenario
    trials = []
    for s in range(a.seeds):
        delay = DelayConfig(a.delay_prob, a.max_delay, 0.0, s)
        for m in a.methods:
            for name in a.settings:
                admm = replace(SHARED.admm, method=m, solver=SETTINGS[name], d_max=delay.d_max, r_min=sc.r_min)
                trials.append(Trial(OneShot(scenario=sc, admm=admm, delay=delay, iterations=30), tag=name))
    run_trials(trials, a.out, workers=a.workers, progress=lambda k, n, row: print(f"[{k}/{n}] {row['key']} success={row['success']}", flush=True))
    with a.out.open() as f:
        rows = list(csv.DictReader(f))
    print("| method | solver setting | success | median final primal | median min separation |")
    print("|---|---|---|---|---|")
    for m in a.methods:
        for name in a.settings:
            sel = [r for r in rows if r["tag"] == name and r["method"] == m and float(r["delay_prob"]) == a.delay_prob and int(r["max_delay"]) == a.max_delay]
            if sel:
                ok = sum(r["success"] == "1" for r in sel)
                pr = statistics.median(float(r["final_primal"]) for r in sel)
                ms = statistics.median(float(r["min_separation"]) for r in sel)
                print(f"| {m} | {name} | {ok}/{len(sel)} | {pr:.1f} | {ms:.3f} |")


if __name__ == "__main__":
    main()
