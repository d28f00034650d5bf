"""What a warehouse robot does after its new goal: speed, distance to the goal and heading
for 40 control steps after each of its first two goal changes (docs/results.md section 2b).

    python scripts/diag/warehouse_parking.py [--method fc] [--delay-prob 0.3] [--seed 0] [--sqp-steps 1]
    python scripts/diag/warehouse_parking.py --restart-at-rest 0.05 1.0   # the remedy, tried: see below

`--restart-at-rest V D` tries the remedy of docs/results.md section 2b without changing the
library's default: a robot slower than V m/s and more than D m from its goal has its own plan
restarted from the steering guess at that step, as on a new goal.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig  # noqa: E402
from swarm.run.inproc import run_mpc  # noqa: E402
from swarm.run.spec import RecedingHorizon  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--method", default="fc")
    ap.add_argument("--delay-prob", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sqp-steps", type=int, default=1)
    ap.add_argument("--restart-at-rest", type=float, nargs=2, metavar=("V", "D"))
    a = ap.parse_args()
    if a.restart_at_rest:
        import swarm.run.inproc

        v_max, d_min = a.restart_at_rest
        base = swarm.run.inproc.rebase_agent
        restarts = [0]

        def rebase(ag, sc, t, states, nb, hold, goal, pinned=frozenset()):
            me = states[nb[0]]
            r = abs(me[3]) < v_max and np.linalg.norm(me[:2] - goal[:2]) > d_min
            restarts[0] += int(r)
            base(ag, sc, t, states, nb, hold, goal, pinned, restart=r)

        swarm.run.inproc.rebase_agent = rebase
    goals: list[np.ndarray] = []
    cfg = RecedingHorizon(scenario="warehouse", method=a.method, delay=DelayConfig(a.delay_prob, 2, 0.0, a.seed), backend="kinematic", sqp_steps=a.sqp_steps, safety=SafetyConfig())
    r = run_mpc(cfg, on_step=lambda s, states, task: goals.append(task.goals.copy()))
    s = r.summary
    print({k: s.get(k) for k in ("success", "collisions", "deliveries", "deadlocks", "sim_time_s", "fallbacks", "solver_failures")}, "restarts at rest:", restarts[0] if a.restart_at_rest else "off")
    x, G = r.x, np.array(goals)
    for i in range(x.shape[0]):
        changes = [k for k in range(1, len(G)) if not np.array_equal(G[k, i], G[k - 1, i])]
        print(f"robot {i}: goal changes at steps {changes[:6]}")
        for c in changes[:2]:
            seg = slice(c, min(c + 40, len(G)))
            dist = np.linalg.norm(x[i, seg, :2] - G[c, i, :2], axis=1)
            print(f"  after step {c}: v {np.round(x[i, seg, 3][::5], 2).tolist()}  dist {np.round(dist[::5], 2).tolist()}  theta {np.round(x[i, seg, 2][::5], 2).tolist()}")


if __name__ == "__main__":
    main()
