"""CPU seconds of trajopt trials, where they go, and the projected time of `swarm experiment trajopt`.

    OPENBLAS_NUM_THREADS=1 python scripts/bench_trial.py            # P in {0, 0.4, 0.8}, seed 0
    OPENBLAS_NUM_THREADS=1 python scripts/bench_trial.py --probs 0.4 --methods da

CPU time (time.process_time), not wall time: the machine is shared. Each trial is split
into agent construction (LocalQP build), OSQP setup, OSQP solve, OSQP update (a new
matrix value refactorises the KKT system) and the rest (Python: linearisation, consensus,
delay model, metrics). The projection prices every distinct computation of the built-in
trajopt experiment (swarm/experiments/spec.py, Trial.computation_key) at the measured
trial of its method with the nearest delay probability, and divides by the workers.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

import osqp  # noqa: E402

import swarm.run.inproc as inproc  # noqa: E402
from bridge.delay import DelayConfig  # noqa: E402
from swarm.experiments.spec import build_trials, load_spec  # noqa: E402
from swarm.experiments.trials import run_trial  # noqa: E402


class _Clock:
    """Accumulates CPU time spent inside wrapped callables."""

    def __init__(self) -> None:
        self.t = {"build": 0.0, "osqp_setup": 0.0, "osqp_solve": 0.0, "osqp_update": 0.0}

    def wrap(self, owner, name: str, bucket: str) -> None:
        f = getattr(owner, name)

        def timed(*a, **k):
            c = time.process_time()
            try:
                return f(*a, **k)
            finally:
                self.t[bucket] += time.process_time() - c

        setattr(owner, name, timed)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--methods", nargs="*", default=None)
    ap.add_argument("--probs", nargs="*", type=float, default=[0.0, 0.4, 0.8])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    spec = load_spec("trajopt")
    methods = a.methods or list(spec.methods)
    clock = _Clock()
    clock.wrap(inproc, "build_agents", "build")
    clock.wrap(osqp.OSQP, "setup", "osqp_setup")  # LocalQP sets OSQP up at its first solve
    clock.wrap(osqp.OSQP, "solve", "osqp_solve")
    clock.wrap(osqp.OSQP, "update", "osqp_update")
    measured: dict[tuple[str, float], float] = {}
    out = []
    for p in a.probs:
        for m in methods:
            t = next(t for t in build_trials(replace(spec, methods=(m,), delay_prob=(p,), max_delay=(2,), trials=1)))
            t = replace(t, delay=DelayConfig(t.delay.delay_prob, t.delay.max_delay, 0.0, a.seed))
            before = dict(clock.t)
            c0 = time.process_time()
            row = run_trial(t)
            cpu = time.process_time() - c0
            parts = {k: round(clock.t[k] - before[k], 2) for k in clock.t}
            parts["python_rest"] = round(cpu - sum(parts.values()), 2)
            measured[(m, p)] = cpu
            out.append({"method": m, "delay_prob": p, "cpu_s": round(cpu, 2), **parts, "success": row["success"], "cost": round(row["cost"], 4)})
            print(json.dumps(out[-1]), flush=True)
    # projection over the full experiment's distinct computations
    full = build_trials(spec)
    distinct = {getattr(t, "computation_key", t.key): t for t in full}  # older runners: every trial its own
    cpu_total = 0.0
    for t in distinct.values():
        ps = [p for (m, p) in measured if m == t.admm.method]
        if not ps:
            continue
        p = min(ps, key=lambda q: abs(q - t.delay.delay_prob))
        cpu_total += measured[(t.admm.method, p)]
    priced = all(any(m == t.admm.method for (m, _) in measured) for t in distinct.values())
    print(json.dumps({
        "experiment_trials": len(full), "distinct_computations": len(distinct),
        "projected_cpu_s": round(cpu_total), "workers": a.workers,
        "projected_wall_min": round(cpu_total / a.workers / 60, 1),
        "every_method_measured": priced,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
