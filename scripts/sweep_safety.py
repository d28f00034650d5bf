"""The sweep that chose the safety filter's barrier rate gamma (shared by every method, scenario
and robot model; agent/safety.SafetyConfig).

Dubins circle, P_delay=0.6 (the hardest condition of the table, where collisions happen without
the filter), seeds 100-101 (disjoint from the evaluation seeds 0-9), methods DA, FP, FC,
gamma 0.15 / 0.3 / 0.6, the other parameters at their defaults (buffer 0.05 m, brake 0.8).
Criterion: no collision first, then most successes, then fewest interventions.

    python scripts/sweep_safety.py [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.safety import SafetyConfig  # noqa: E402
from bridge.delay import DelayConfig  # noqa: E402
from swarm.experiments.runner import run_trials  # noqa: E402
from swarm.experiments.trials import Trial, read_rows, run_trial  # noqa: E402
from swarm.run.spec import RecedingHorizon  # noqa: E402

GAMMAS = (0.15, 0.3, 0.6)
METHODS = ("da", "fp", "fc")
SEEDS = (100, 101)


@dataclass(frozen=True)
class SweepTrial:
    trial: Trial
    gamma: float

    @property
    def key(self) -> str:
        return f"{self.trial.key}|gamma={self.gamma}"

    @property
    def fields(self) -> list[str]:
        return [*self.trial.fields, "gamma"]


def run_one(t: SweepTrial) -> dict:
    return {**run_trial(t.trial), "key": t.key, "gamma": t.gamma}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    path = ROOT / "docs" / "sweeps" / "safety.csv"
    trials = [SweepTrial(Trial(RecedingHorizon(scenario="circle", method=m, delay=DelayConfig(0.6, 2, 0.0, s), backend="kinematic",
                                               safety=replace(SafetyConfig(enabled=True), gamma=g))), g)
              for s in SEEDS for g in GAMMAS for m in METHODS]
    run_trials(trials, path, workers=a.workers, fn=run_one, fields=trials[0].fields,
               progress=lambda n, t, r: print(f"{n}/{t} {r['key']} success={r['success']} collisions={r['collisions']} interventions={r['interventions']}", flush=True))
    rows = read_rows(path)
    lines = ["| gamma | collisions | successes at P=0.6 (DA+FP+FC, 2 seeds) | deadlocks | interventions (median per trial) | min separation (min, m) | makespan of successes (mean, s) |",
             "|---|---|---|---|---|---|---|"]
    best = None
    for g in GAMMAS:
        sel = [r for r in rows if float(r["gamma"]) == g]
        col = sum(int(r["collisions"] > 0) for r in sel)
        s = sum(int(r["success"]) for r in sel)
        iv = float(np.median([r["interventions"] for r in sel]))
        mk = [r["makespan_s"] for r in sel if r["success"]]
        dl = sum(int(r["safety_deadlocks"] or 0) for r in sel)
        lines.append(f"| {g} | {col} | {s}/{len(sel)} | {dl} | {iv:.0f} | {min(r['min_separation'] for r in sel):.3f} | {np.mean(mk) if mk else float('nan'):.2f} |")
        score = (-col, s, -iv)
        if best is None or score > best[1]:
            best = (g, score)
    lines.append(f"\nChosen: **gamma={best[0]}**")
    path.with_suffix(".md").write_text("# Safety filter sweep (barrier rate gamma)\n\n`python scripts/sweep_safety.py --workers 2`\n\n" + "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
