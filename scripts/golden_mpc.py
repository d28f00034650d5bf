"""Save or compare the outputs of in-process MPC runs (a speed-up must not change them).

    python scripts/golden_mpc.py save DIR      # before a change
    python scripts/golden_mpc.py compare DIR   # after: max differences per run, CPU before/after
Runs: circle (8 cars), methods da, lb, fp, rb, fc at P_delay 0 and 0.6 (max delay 2), seed 0,
`--time-limit` seconds of sim time (default 3.0: 40 control steps), kinematic backend.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from golden import check  # scripts/golden.py

from bridge.delay import DelayConfig
from swarm.run.inproc import run_mpc
from swarm.run.spec import RecedingHorizon

METHODS = ("da", "lb", "fp", "rb", "fc")
PROBS = (0.0, 0.6)
SERIES = ("primal_residual", "dual_residual", "disagreement")


def run_one(method: str, p: float, time_limit: float, backend: str) -> tuple[dict, float, float]:
    cfg = RecedingHorizon(scenario="circle", method=method, delay=DelayConfig(p, 2, 0.0, 0), backend=backend, time_limit=time_limit)
    c0, w0 = time.process_time(), time.perf_counter()
    r = run_mpc(cfg)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    s = r.summary
    data = {"x": r.x, "u": r.u, "plans": r.plans, "fallbacks": s["fallbacks"], "failures": s["solver_failures"], "success": int(s["success"])}
    for k in SERIES:
        data[k] = np.array(s[k], dtype=float)
    return data, cpu, wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=("save", "compare"))
    ap.add_argument("dir", type=Path)
    ap.add_argument("--time-limit", type=float, default=3.0)
    ap.add_argument("--backend", default="kinematic", choices=("kinematic", "pybullet"))
    ap.add_argument("--methods", default=",".join(METHODS))
    a = ap.parse_args()
    a.dir.mkdir(parents=True, exist_ok=True)
    cpu_file = a.dir / ("cpu_before.json" if a.mode == "save" else "cpu_after.json")
    cpus = {}
    worst = 0.0
    for m in a.methods.split(","):
        for p in PROBS:
            name = f"{m}_p{p}"
            data, cpu, wall = run_one(m, p, a.time_limit, a.backend)
            cpus[name] = {"cpu_s": cpu, "wall_s": wall, "load": os.getloadavg()[0]}
            worst = max(worst, check(a.mode, a.dir / f"{name}.npz", name, data, cpu))
    cpu_file.write_text(json.dumps(cpus, indent=2))
    if a.mode == "compare":
        print(f"worst difference over all runs: {worst:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
