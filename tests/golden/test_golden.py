"""Every solver backend reproduces the golden runs (runs.json, solved with OSQP by regen.py):
the same success and costs within 0.5 %."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.golden.runs import GOLDEN_RUNS, run_golden

GOLDEN = json.loads((Path(__file__).resolve().parent / "runs.json").read_text())
COST_RTOL = 5e-3


@pytest.mark.parametrize("backend", ["osqp", "piqp", "hybrid"])
@pytest.mark.parametrize("name", GOLDEN_RUNS)
def test_backend_reproduces_the_golden_run(name, backend):
    want = GOLDEN[name]
    got = run_golden(name, backend)
    assert want["success"], "a golden run must succeed"
    assert got["success"] == want["success"] and got["collisions"] == want["collisions"] == 0
    assert abs(got["cost"] - want["cost"]) <= COST_RTOL * abs(want["cost"]), (got["cost"], want["cost"])
