"""Every solver backend reproduces the golden runs (runs.json, solved with OSQP by regen.py):
the same success and costs within 0.5 %. With OSQP, the backend that made them, a run's outputs
are what they were to 1e-9: a refactor or a speed-up that changes a result fails here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.golden.runs import GOLDEN_RUNS, run_golden

GOLDEN = json.loads((Path(__file__).resolve().parent / "runs.json").read_text())
COST_RTOL = 5e-3
SAME_RTOL = 1e-9  # OSQP's path is deterministic on one machine


@pytest.mark.parametrize("backend", ["osqp", "piqp", "hybrid"])
@pytest.mark.parametrize("name", GOLDEN_RUNS)
def test_backend_reproduces_the_golden_run(name, backend):
    want = GOLDEN[name]
    got = run_golden(name, backend)
    assert want["success"], "a golden run must succeed"
    assert got["success"] == want["success"] and got["collisions"] == want["collisions"] == 0
    assert abs(got["cost"] - want["cost"]) <= COST_RTOL * abs(want["cost"]), (got["cost"], want["cost"])
    if backend == "osqp":
        for k in ("cost", "min_separation", "makespan_s"):
            if k in want:
                assert abs(got[k] - want[k]) <= SAME_RTOL * abs(want[k]), (k, got[k], want[k])
