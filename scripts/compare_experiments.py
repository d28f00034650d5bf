"""Every cell of an experiment's tables, before and after a change (here: the local-QP solver).

    python scripts/compare_experiments.py docs/experiments/mpc-circle/osqp/trials.csv docs/experiments/mpc-circle/trials.csv

A cell is (max_delay, delay_prob, method[, global_update]): success x/n, and the mean of the
experiment's measure over successful trials (trajopt: cost; MPC: makespan). Prints one
markdown table with the cells that changed marked, and Fisher's exact test of the two
success counts where they differ (scipy).
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.stats import fisher_exact


def _cells(path: Path) -> tuple[dict, str]:
    rows = list(csv.DictReader(Path(path).open()))
    measure = "cost" if "cost" in rows[0] else "makespan_s"
    out: dict = defaultdict(list)
    for r in rows:
        label = r["method"] + (f"/{r['global_update']}" if r.get("global_update") not in (None, "", "full") else "")
        out[(int(r["max_delay"]), float(r["delay_prob"]), label)].append(r)
    return out, measure


def _stat(rows: list[dict], measure: str) -> tuple[int, int, float]:
    ok = [r for r in rows if r["success"] == "1"]
    vals = [float(r[measure]) for r in ok if r[measure] not in ("", "None", "nan")]
    return len(ok), len(rows), float(np.mean(vals)) if vals else float("nan")


def compare(old: Path, new: Path, rel: float = 5e-3) -> str:
    a, measure = _cells(old)
    b, _ = _cells(new)
    lines = [f"| d_max | P_delay | method | success before | after | mean {measure} before | after | change |", "|---|---|---|---|---|---|---|---|"]
    changed = 0
    for key in sorted(set(a) | set(b)):
        sa, sb = _stat(a.get(key, []), measure), _stat(b.get(key, []), measure)
        what = []
        if (sa[0], sa[1]) != (sb[0], sb[1]):
            p = fisher_exact([[sa[0], sa[1] - sa[0]], [sb[0], sb[1] - sb[0]]])[1] if sa[1] and sb[1] else float("nan")
            what.append(f"success (Fisher p = {p:.2g})")
        if np.isfinite(sa[2]) and np.isfinite(sb[2]) and abs(sb[2] - sa[2]) > rel * abs(sa[2]):
            what.append(f"{measure} {100 * (sb[2] - sa[2]) / sa[2]:+.1f} %")
        elif np.isfinite(sa[2]) != np.isfinite(sb[2]):
            what.append(f"{measure} defined only {'before' if np.isfinite(sa[2]) else 'after'}")
        changed += bool(what)
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {sa[0]}/{sa[1]} | {sb[0]}/{sb[1]} | {sa[2]:.3f} | {sb[2]:.3f} | {'**' + '; '.join(what) + '**' if what else ''} |")
    lines.append("")
    lines.append(f"{changed} of {len(set(a) | set(b))} cells changed (success count, or mean {measure} by more than {100 * rel:.1f} %).")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--rel", type=float, default=5e-3, help="relative change of the mean that counts as a change (default 0.5 %%)")
    a = ap.parse_args()
    print(compare(a.old, a.new, a.rel))


if __name__ == "__main__":
    main()
