"""Save or compare the full outputs of a handful of trajopt trials (a speed-up must not change them).

    python scripts/golden_trials.py save DIR      # before a change
    python scripts/golden_trials.py compare DIR   # after: max difference per trial, and which outputs differ
Trials: the experiment's trial configuration (swarm/experiments/spec.py) for methods
da, lb, fp, rb, fc at P_delay 0 and 0.4 (max delay 2), seeds 0 and 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from golden import check  # scripts/golden.py

from bridge.delay import DelayConfig
from swarm.experiments.spec import build_trials, load_spec
from swarm.run.inproc import run_plan
from swarm.run.spec import OneShot

METHODS = ("da", "lb", "fp", "rb", "fc")
PROBS = (0.0, 0.4)
SEEDS = (0, 1)
SERIES = ("primal_residual", "dual_residual", "primal_residual_owner", "disagreement")


def golden_trials(methods=METHODS, probs=PROBS, seeds=SEEDS, max_delay=2):
    spec = replace(load_spec("trajopt"), methods=tuple(methods), delay_prob=tuple(probs), max_delay=(max_delay,), trials=1)
    base = build_trials(spec)
    out = []
    for s in seeds:
        for t in base:
            out.append(replace(t, delay=DelayConfig(t.delay.delay_prob, t.delay.max_delay, 0.0, s)))
    return out


def run_one(trial):
    admm = replace(trial.admm, d_max=trial.delay.d_max, r_min=trial.scenario.r_min)
    c0 = time.process_time()
    r = run_plan(OneShot(scenario=trial.scenario, admm=admm, delay=trial.delay, iterations=trial.iterations))
    cpu = time.process_time() - c0
    s = r.summary
    data = {"x": r.x, "u": r.u, "cost": s["cost"], "success": int(s["success"]), "failures": s["solver_failures"]}
    for k in SERIES:
        data[k] = np.array(s[k], dtype=float)
    return data, cpu


def name(trial) -> str:
    return f"{trial.admm.method}_p{trial.delay.delay_prob}_d{trial.delay.max_delay}_s{trial.delay.seed}"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=("save", "compare"))
    ap.add_argument("dir", type=Path)
    ap.add_argument("--methods", nargs="*", default=list(METHODS))
    a = ap.parse_args()
    a.dir.mkdir(parents=True, exist_ok=True)
    worst = 0.0
    for t in golden_trials(methods=a.methods):
        data, cpu = run_one(t)
        worst = max(worst, check(a.mode, a.dir / f"{name(t)}.npz", name(t), data, cpu))
    if a.mode == "compare":
        print(f"worst difference over all runs: {worst:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
