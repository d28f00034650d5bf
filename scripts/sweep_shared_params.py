"""The sweep that chose the shared trajopt parameters (cost scale, collision margin).

One choice for all methods. Criterion, fixed before running: every method succeeds at
zero delay; then the most successes summed over DA, LB, FP and RB at P_delay=0.6,
max_delay=2 with the `full` update; tie-break: lower mean cost. Seeds 100-102 are held out
from the evaluation seeds (0-19). Output: docs/sweeps/trajopt_shared_params.csv and .md.

    python scripts/sweep_shared_params.py [--workers 1]
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.admm import ADMMConfig  # noqa: E402
from agent.qp_solvers import SolverConfig  # noqa: E402
from bridge.delay import DelayConfig  # noqa: E402
from sim.scenarios.trajopt import CircleSwapConfig, CostWeights  # noqa: E402
from swarm.experiments.runner import run_trials  # noqa: E402
from swarm.experiments.trials import Trial, read_rows  # noqa: E402
from swarm.run.spec import OneShot  # noqa: E402

OSQP = SolverConfig("osqp")  # the local-QP solver when this sweep was run

SCALES = (0.03, 0.1, 0.3)
MARGINS = (0.05, 0.1, 0.2)
SEEDS = (100, 101, 102)
METHODS = ("da", "lb", "fp", "rb")
BASE = CostWeights(q_pos=1.0, q_vel=0.0, r=0.1, qf_pos=100.0, qf_vel=100.0)


def weights(scale: float) -> CostWeights:
    return CostWeights(BASE.q_pos * scale, BASE.q_vel * scale, BASE.r * scale, BASE.qf_pos * scale, BASE.qf_vel * scale)


def trials():
    for s in SCALES:
        for m in MARGINS:
            tag = f"scale={s},margin={m}"
            sc = CircleSwapConfig(cost=weights(s))
            for meth in ("da", "rb"):
                d = DelayConfig(0.0, 2, 0.0, SEEDS[0])
                yield Trial(OneShot(sc, ADMMConfig(method=meth, margin=m, d_max=d.d_max, r_min=sc.r_min, solver=OSQP), d), tag)
            for meth in METHODS:
                for seed in SEEDS:
                    d = DelayConfig(0.6, 2, 0.0, seed)
                    yield Trial(OneShot(sc, ADMMConfig(method=meth, margin=m, d_max=d.d_max, r_min=sc.r_min, solver=OSQP), d), tag)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    out = Path(__file__).resolve().parents[1] / "docs" / "sweeps" / "trajopt_shared_params.csv"
    run_trials(list(trials()), out, workers=args.workers, progress=lambda n, t, r: print(f"{n}/{t} {r['key']} success={r['success']}", flush=True))
    rows = read_rows(out)
    agg = defaultdict(lambda: {"zero_ok": True, "succ": 0, "n": 0, "cost": []})
    for r in rows:
        a = agg[r["tag"]]
        if r["delay_prob"] == 0:
            a["zero_ok"] &= bool(r["success"])
        else:
            a["succ"] += r["success"]
            a["n"] += 1
            if r["success"]:
                a["cost"].append(r["cost"])
    lines = ["| config | all succeed at P=0 | successes at P=0.6 (DA+LB+FP+RB) | mean cost of successes |", "|---|---|---|---|"]
    best = None
    for tag, a in sorted(agg.items()):
        mc = sum(a["cost"]) / len(a["cost"]) if a["cost"] else float("inf")
        lines.append(f"| {tag} | {a['zero_ok']} | {a['succ']}/{a['n']} | {mc:.2f} |")
        score = (a["zero_ok"], a["succ"], -mc)
        if best is None or score > best[0]:
            best = (score, tag)
    lines.append(f"\nChosen: **{best[1]}**")
    (out.with_suffix(".md")).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
