"""The sweep that chose the drones' speed limit (shared by every method).

Ten drones, P_delay = 0 (no delay: the criterion cannot favour a method under delay), seeds
100-101 (disjoint from the evaluation seeds 0-4), DA (at P = 0 the same computation as LB
and FP) and FC, speed limits per axis 3 / 2 / 1.5 / 1 m/s. Criterion: of the speeds at
which the zero-delay DA swap succeeds on both seeds, the one whose makespan is nearest the
paper's synchronous ADMM (6.68 s, its Table IV). For every collision it also logs when the
colliding pair first entered each other's 3-nearest neighbourhood, and how far apart they
were then: the mechanism of the failures at high speed.

    python scripts/sweep_drone_speed.py [--workers 2]
"""

from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim.scenarios.mpc as scenarios  # noqa: E402
from agent.horizon import neighbourhoods  # noqa: E402
from agent.safety import SafetyConfig
from bridge.delay import DelayConfig  # noqa: E402
from swarm.experiments.runner import run_trials  # noqa: E402
from swarm.run.inproc import run_mpc  # noqa: E402
from swarm.run.spec import RecedingHorizon  # noqa: E402

SPEEDS = (3.0, 2.0, 1.5, 1.0)
METHODS = ("da", "fc")
SEEDS = (100, 101)
PAPER_MAKESPAN = 6.68
FIELDS = ["key", "v_max", "method", "seed", "success", "makespan_s", "sim_time_s", "collisions", "min_separation", "fallbacks", "entered", "wall_s"]


@dataclass(frozen=True)
class SpeedTrial:
    v_max: float
    method: str
    seed: int

    @property
    def key(self) -> str:
        return f"drones|{self.method}|v_max={self.v_max}|{self.seed}"


def run(t: SpeedTrial) -> dict:
    v, method, seed = t.v_max, t.method, t.seed
    scenarios.DRONE_V_MAX = v  # this worker process's scenario (the sweep runs one trial at a time per worker)
    nbrs: list[list[list[int]]] = []
    r = run_mpc(RecedingHorizon(scenario="drones", method=method, delay=DelayConfig(0.0, 2, 0.0, seed), backend="kinematic", safety=SafetyConfig()),
                on_step=lambda s, states, task: nbrs.append(neighbourhoods(states, (0, 1, 2), 3)))
    s = r.summary
    x = r.x[:, :, :3]
    entered = []
    for i, j in s["collision_pairs"]:
        steps = [k for k, nb in enumerate(nbrs) if j in nb[i] or i in nb[j]]
        k = steps[0] if steps else len(nbrs) - 1
        d = float(np.linalg.norm(x[i, k + 1] - x[j, k + 1]))
        entered.append(f"{i}-{j}: {len(nbrs) - k} steps before contact at {d:.2f} m")
    return {"key": t.key, "v_max": v, "method": method, "seed": seed, "success": int(s["success"]), "makespan_s": s["makespan_s"],
            "sim_time_s": round(s["sim_time_s"], 3), "collisions": s["collisions"], "min_separation": round(s["min_separation"], 3),
            "fallbacks": s["fallbacks"], "entered": "; ".join(entered), "wall_s": round(s["timings"]["wall_s"], 1)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args()
    path = ROOT / "docs" / "sweeps" / "drone_speed.csv"
    trials = [SpeedTrial(v, m, s) for v in SPEEDS for s in SEEDS for m in METHODS]
    run_trials(trials, path, workers=a.workers, fn=run, fields=FIELDS, progress=lambda n, total, r: print(f"{n}/{total} {r}", flush=True))
    rows = list(csv.DictReader(path.open()))
    lines = ["| v_max (m/s) | method | successes (2 seeds) | makespan of successes (s) | min separation (m) | colliding pairs entered the 3 nearest |", "|---|---|---|---|---|---|"]
    best = None
    for v in SPEEDS:
        for m in METHODS:
            sel = [r for r in rows if float(r["v_max"]) == v and r["method"] == m]
            ok = [float(r["makespan_s"]) for r in sel if r["success"] == "1"]
            ent = "; ".join(r["entered"] for r in sel if r["entered"]) or "-"
            mk = ", ".join(f"{t:.2f}" for t in ok) or "-"
            lines.append(f"| {v} | {m} | {len(ok)}/{len(sel)} | {mk} | {min(float(r['min_separation']) for r in sel):.3f} | {ent} |")
            if m == "da" and len(ok) == len(sel) == len(SEEDS):
                gap = abs(np.mean(ok) - PAPER_MAKESPAN)
                if best is None or gap < best[1] - 1e-9:
                    best = (v, gap)
    lines.append(f"\nChosen: **v_max = {best[0] if best else 'none'}** (criterion in the script's docstring)")
    path.with_suffix(".md").write_text("# Drone speed-limit sweep\n\n" + "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
