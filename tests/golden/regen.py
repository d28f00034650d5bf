"""Regenerate the golden fixtures of tests/golden (run from the repository root).

    python tests/golden/regen.py qp      # qp_{mpc,trajopt,drones}.npz: local QPs captured from in-process runs
    python tests/golden/regen.py runs    # runs.json: the golden in-process runs, solved with OSQP

The QP fixtures are standalone problems (each solved cold in the tests); the runs are the
project's first solver path, so the other backends are compared with it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from swarm.bench.solvers import Capture, Sequence, capture_mpc, capture_trajopt
from tests.golden.runs import GOLDEN_RUNS, run_golden


def _standalone(cap: Capture, picks: list[tuple[int, int]], family: str) -> Capture:
    """Solves `picks` ((sequence, solve index)) as one-solve sequences, flagged as set-ups."""
    out = []
    for s, k in picks:
        seq = cap.sequences[s]
        d = seq.solves()[k]
        d.p_changed = d.a_changed = True
        out.append(Sequence(seq.structure, [("solve", d)]))
    return Capture(family, cap.source + f"; solves {picks}", out)


def regen_qp() -> None:
    mpc = capture_mpc("circle", 8, ((20, 21),))
    _standalone(mpc, [(0, 1), (0, 6), (3, 2), (5, 9)], "mpc").save(HERE / "qp_mpc.npz")
    tj = capture_trajopt((0,))
    _standalone(tj, [(0, 3), (0, 47), (0, 120)], "trajopt").save(HERE / "qp_trajopt.npz")
    dr = capture_mpc("drones", None, ((4, 5),))
    _standalone(dr, [(0, 2), (4, 7)], "drones").save(HERE / "qp_drones.npz")


def regen_runs() -> None:
    out = {name: run_golden(name, "osqp") for name in GOLDEN_RUNS}
    (HERE / "runs.json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    what = sys.argv[1:] or ["qp", "runs"]
    if "qp" in what:
        regen_qp()
    if "runs" in what:
        regen_runs()
