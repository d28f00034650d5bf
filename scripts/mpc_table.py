"""Issue #4's in-process MPC tables: Dubins circle, warehouse, drones, every method.

    python scripts/mpc_table.py [--workers 1] [--report-only]

Rows go to docs/mpc/trials.csv as each trial ends (resumable: done keys are skipped);
docs/mpc/table.md is written from whatever rows exist. Trials are ordered so that an
interrupted run has the most informative subset: circle seeds 0-4, drones and warehouse
seed 0, circle seeds 5-9, then the remaining warehouse and drone seeds. Every method uses
the same MPCConfig (swarm/mpc.py defaults); kinematic backend (the PyBullet world is for
the multi-process sim and rendering; the in-process physics is the same true model).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bridge.delay import DelayConfig  # noqa: E402
from swarm.experiments.mpc_trials import MPC_FIELDS, MPCTrial, read_mpc_rows, run_mpc_trial  # noqa: E402
from swarm.experiments.runner import run_trials  # noqa: E402

CIRCLE = ((0.0, 0.2, 0.6), ("da", "lb", "fp", "rb", "fc"))
WAREHOUSE = ((0.3, 0.6), ("da", "fp"))
DRONES = ((0.0, 0.3, 0.6), ("da", "lb", "fp", "fc"))
PAPER = {  # success counts transcribed in issue #4 (../shared/paper-results.toml)
    ("circle", "da"): "10/10/9", ("circle", "lb"): "10/10/6", ("circle", "fp"): "10/9/4", ("circle", "rb"): "10/8/0", ("circle", "fc"): "10/6/0",
    ("warehouse", "da"): "5/4", ("warehouse", "fp"): "5/3",
    ("drones", "da"): "5/5/3", ("drones", "lb"): "5/4/2", ("drones", "fp"): "5/2/0", ("drones", "fc"): "0/0/0",
}


def _block(scenario: str, spec, seeds) -> list[MPCTrial]:
    ps, methods = spec
    return [MPCTrial(scenario, m, DelayConfig(p, 2, 0.0, s)) for s in seeds for m in methods for p in ps]


def trials() -> list[MPCTrial]:
    return (
        _block("circle", CIRCLE, range(0, 5))
        + _block("drones", DRONES, [0])
        + _block("warehouse", WAREHOUSE, [0])
        + _block("circle", CIRCLE, range(5, 10))
        + _block("warehouse", WAREHOUSE, range(1, 5))
        + _block("drones", DRONES, range(1, 5))
    )


def _fmt(v, f="{:.2f}"):
    return "—" if v is None or (isinstance(v, float) and np.isnan(v)) else f.format(v)


def table(rows: list[dict]) -> str:
    out = []
    for name, (ps, methods) in (("circle", CIRCLE), ("warehouse", WAREHOUSE), ("drones", DRONES)):
        sel = [r for r in rows if r["scenario"] == name]
        if not sel:
            continue
        out += [f"\n## {name}\n", "| method | P_delay | success | makespan s (mean of successes) | collisions (trials) | fallbacks (mean) | deliveries (mean) | deadlocks | mean primal | paper success |", "|---|---|---|---|---|---|---|---|---|---|"]
        for m in methods:
            for p in ps:
                c = [r for r in sel if r["method"] == m and r["delay_prob"] == p]
                if not c:
                    continue
                s = sum(int(r["success"]) for r in c)
                mk = [r["makespan_s"] for r in c if r["success"] and not np.isnan(r["makespan_s"])]
                dl = [r["deliveries"] for r in c if not (isinstance(r["deliveries"], float) and np.isnan(r["deliveries"]))]
                dd = [r["deadlocks"] for r in c if not (isinstance(r["deadlocks"], float) and np.isnan(r["deadlocks"]))]
                out.append(
                    f"| {m.upper()} | {p} | {s}/{len(c)} | {_fmt(np.mean(mk) if mk else None)} | {sum(r['collisions'] > 0 for r in c)} | "
                    f"{np.mean([r['fallbacks'] for r in c]):.1f} | {_fmt(np.mean(dl) if dl else None, '{:.1f}')} | {_fmt(sum(dd) if dd else None, '{:.0f}')} | "
                    f"{_fmt(np.nanmean([r['mean_primal'] for r in c]), '{:.3g}')} | {PAPER.get((name, m), '—')} |"
                )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    path = ROOT / "docs" / "mpc" / "trials.csv"
    t0 = time.time()
    if not args.report_only:
        run_trials(trials(), path, workers=args.workers, fn=run_mpc_trial, fields=MPC_FIELDS,
                   progress=lambda n, t, r: print(f"{n}/{t} {r['key']} success={r['success']} wall={r['wall_s']:.0f}s", flush=True))
    rows = read_mpc_rows(path)
    (path.parent / "table.md").write_text(
        "# Receding-horizon MPC (in-process, kinematic backend): issue #4 tables\n\n"
        "Max delay 2 iterations, 10 ADMM iterations x 1 SQP step per control step, 3 nearest neighbours, "
        "shared MPCConfig for every method (swarm/mpc.py). Paper column: success at the listed delay "
        "probabilities, in order.\n" + table(rows) + f"\n\n{len(rows)} trials in docs/mpc/trials.csv.\n"
    )
    print(table(rows))


if __name__ == "__main__":
    main()
