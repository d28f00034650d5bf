"""The check behind the weight of the MPC soft (exact-L1) collision rows (shared by every method
and scenario): the Dubins circle, 8 cars, DA-ADMM, P_delay 0, seed 0, margin 0.2, kinematic
backend, safety filter off, with w in {100, 1000, 10000}. Prints the table of
docs/sweeps/mpc_soft_weight.md for the local-QP solver given (default: the current MPC solver;
the published table was run with OSQP, `--solver osqp`).

    python scripts/sweep_mpc_soft_weight.py [--solver osqp] [--weights 100 1000 10000]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.qp_solvers import with_backend  # noqa: E402
from agent.safety import SafetyConfig  # noqa: E402
from bridge.delay import DelayConfig  # noqa: E402
from swarm.run.inproc import run_mpc  # noqa: E402
from swarm.run.spec import RecedingHorizon  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--solver", default=None, help="local-QP backend (default: the MPC default)")
    ap.add_argument("--weights", type=float, nargs="+", default=[100.0, 1000.0, 10000.0])
    a = ap.parse_args()
    base = RecedingHorizon()
    solver = with_backend(base.solver, a.solver) if a.solver else base.solver
    print(f"solver {solver.backend}\n")
    print("| w | success | min separation (m) | makespan (s) | solver failures | fallback steps | mean step (ms) |")
    print("|---|---|---|---|---|---|---|")
    for w in a.weights:
        cfg = RecedingHorizon(scenario="circle", method="da", delay=DelayConfig(0.0, 2, 0.0, 0), backend="kinematic", margin=0.2,
                              soft_collisions=w, solver=solver, safety=SafetyConfig())
        s = run_mpc(cfg).summary
        mk = f"{s['makespan_s']:.2f}" if s["success"] else "—"
        print(f"| {w:g} | {'yes' if s['success'] else 'no'} | {s['min_separation']:.3f} | {mk} | {s['solver_failures']} | {s['fallbacks']} | {s['timings']['mpc_step_ms_mean']:.0f} |", flush=True)


if __name__ == "__main__":
    main()
