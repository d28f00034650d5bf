"""The safety filter's effect in the experiments run with `--safety both`: per scenario and
method, the trials without the filter beside the trials with it (successes, collisions,
deadlocks, makespan of the successes, interventions per trial). Markdown on stdout.

    python scripts/safety_table.py [docs/experiments/safety] [--paired]

--paired keeps only the trials whose key was run both ways (the same method, condition and
seed with the filter off and on), so that the two sides compare like with like.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from swarm.experiments.report import failure_mode, safety_of  # noqa: E402
from swarm.experiments.trials import read_rows  # noqa: E402


def main() -> None:
    args = [a for a in sys.argv[1:] if a != "--paired"]
    paired = "--paired" in sys.argv[1:]
    base = Path(args[0]) if args else ROOT / "docs" / "experiments" / "safety"
    print("| scenario | method | trials off / on | successes off → on | collisions off → on | deadlocks off → on | makespan of successes (s) off → on | interventions per trial (median, on) | filter p99 (ms, max over trials) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for d in sorted(p for p in base.iterdir() if (p / "trials.csv").exists()):
        rows = read_rows(d / "trials.csv")
        if paired:  # a trial's condition without its safety mode: method, delay, d_max, seed
            cond = lambda r: (r["method"], r["delay_prob"], r["max_delay"], r["seed"])
            both = {cond(r) for r in rows if safety_of(r) == "off"} & {cond(r) for r in rows if safety_of(r) == "on"}
            rows = [r for r in rows if cond(r) in both]
        for m in dict.fromkeys(r["method"] for r in rows):
            off = [r for r in rows if r["method"] == m and safety_of(r) == "off"]
            on = [r for r in rows if r["method"] == m and safety_of(r) == "on"]

            def count(rs, f):
                return sum(int(bool(f(r))) for r in rs)

            def mk(rs):
                v = [r["makespan_s"] for r in rs if r["success"] and r["makespan_s"] == r["makespan_s"]]
                return f"{np.mean(v):.2f}" if v else "—"

            coll = lambda r: r["collisions"] > 0
            dead = lambda r: not r["success"] and failure_mode(r) == "deadlock"
            iv = [r["interventions"] for r in on if r["interventions"] == r["interventions"]]
            p99 = [r["safety_ms_p99"] for r in on if r["safety_ms_p99"] == r["safety_ms_p99"]]
            filt = f"{np.median(iv):.0f} | {max(p99):.2f}" if iv and p99 else "— | —"
            print(f"| {d.name} | {m.upper()} | {len(off)} / {len(on)} | {count(off, lambda r: r['success'])} → {count(on, lambda r: r['success'])} | "
                  f"{count(off, coll)} → {count(on, coll)} | {count(off, dead)} → {count(on, dead)} | {mk(off)} → {mk(on)} | {filt} |")


if __name__ == "__main__":
    main()
