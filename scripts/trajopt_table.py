"""Issue #2's table: `swarm plan` at N=8, d_max=2, P_delay in {0, 0.2, 0.4, 0.6}, 20 seeds,
every method, both global updates, with Fisher's exact test of each baseline against DA.

    python scripts/trajopt_table.py [--workers 2] [--seeds 20]

Writes docs/trajopt/trials.csv (resumable) and docs/trajopt/table.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.stats import fisher_exact

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bridge.delay import DelayConfig  # noqa: E402
from swarm.experiments.runner import Trial, read_rows, run_trials  # noqa: E402
from swarm.shared_params import SHARED  # noqa: E402

DELAYS = (0.0, 0.2, 0.4, 0.6)
ADMM = ("da", "lb", "fp", "rb")


def trials(seeds: int):
    # blocks of 10 seeds; within a block the `full` update and FC first, then `avg`: an
    # interrupted run leaves every condition of a kind with about as many trials
    for lo in range(0, seeds, 10):
        block = range(lo, min(lo + 10, seeds))
        for rule in ("full", "avg"):
            for seed in block:
                for p in DELAYS:
                    d = DelayConfig(p, 2, 0.0, seed)
                    for m in ADMM:
                        yield Trial("shared", SHARED.scenario, replace(SHARED.admm, method=m, global_update=rule), d)
                    if rule == "full":
                        yield Trial("shared", SHARED.scenario, replace(SHARED.admm, method="fc"), d)


def table(rows: list[dict]) -> str:
    out = [
        "| P_delay | update | method | success | Fisher p vs DA | cost (mean ± sd of successes) | final primal (median) | final disagreement (median, m) | collisions (trials with any) | max goal error (median, m) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in DELAYS:
        for rule in ("full", "avg"):
            da = [r for r in rows if r["delay_prob"] == p and r["method"] == "da" and r["global_update"] == rule]
            for m in ADMM + ("fc",):
                if m == "fc" and rule == "avg":
                    continue
                sel = [r for r in rows if r["delay_prob"] == p and r["method"] == m and (r["global_update"] == rule or m == "fc")]
                if not sel:
                    continue
                s = sum(r["success"] for r in sel)
                n = len(sel)
                if m == "da" or not da:
                    pv = "—"
                else:
                    sd = sum(r["success"] for r in da)
                    pv = f"{fisher_exact([[sd, len(da) - sd], [s, n - s]])[1]:.3g}"
                costs = [r["cost"] for r in sel if r["success"]]
                c = f"{np.mean(costs):.2f} ± {np.std(costs):.2f}" if costs else "—"
                out.append(
                    f"| {p} | {'—' if m == 'fc' else rule} | {m.upper()} | {s}/{n} | {pv} | {c} | "
                    f"{np.median([r['final_primal'] for r in sel]):.3g} | {np.median([r['final_disagreement'] for r in sel]):.3g} | "
                    f"{sum(r['collisions'] > 0 for r in sel)} | {np.median([r['max_goal_error'] for r in sel]):.3f} |"
                )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--report-only", action="store_true", help="write table.md from the trials already run")
    args = ap.parse_args()
    path = ROOT / "docs" / "trajopt" / "trials.csv"
    t0 = time.time()
    if not args.report_only:
        run_trials(list(trials(args.seeds)), path, workers=args.workers, progress=lambda n, t, r: print(f"{n}/{t} {r['key']} success={r['success']}", flush=True))
    rows = read_rows(path)
    md = table(rows)
    (path.parent / "table.md").write_text(
        "# Circle swap, trajectory optimisation: issue #2 table\n\n"
        f"N=8, max delay 2, 30 ADMM x 5 SQP, shared configuration (swarm/shared_params.py), seeds 0-{args.seeds - 1}.\n"
        "Fisher's exact test (two-sided) of each baseline's success count against DA-ADMM with the same global update.\n\n"
        + md
        + f"\n\n{len(rows)} trials; this invocation took {time.time() - t0:.0f} s.\n"
    )
    print(md)


if __name__ == "__main__":
    main()
