"""`swarm plan`: outputs in the docs/architecture.md §7 format, and one-line errors for bad options."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from swarm.cli import main

SUMMARY_KEYS = {
    "method", "seed", "scenario", "config", "success", "collisions", "min_separation", "makespan_s", "goal_errors",
    "cost", "primal_residual", "dual_residual", "staleness", "messages", "timings",
}


def test_plan_writes_design_outputs(tmp_path, capsys):
    rc = main(["plan", "--agents", "3", "--iterations", "2", "--sqp-steps", "1", "--delay-prob", "0.4", "--seed", "3", "--out", str(tmp_path)])
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s)
    assert s["method"] == "da" and s["seed"] == 3 and len(s["primal_residual"]) == 2
    assert set(s["staleness"]) == {"mean", "p95", "max", "histogram"}
    assert set(s["messages"]) >= {"sent", "received", "dropped_by_proxy", "rejected", "recorded"}
    assert s["config"]["delay"]["delay_prob"] == 0.4 and s["config"]["geometry"]["n_agents"] == 3
    t = np.load(tmp_path / "trajectories.npz")
    assert t["x"].shape == (3, 41, 4) and t["u"].shape == (3, 40, 2)
    assert str(t["model"]) == "double_integrator_2d" and float(t["dt"]) == 0.075
    assert {"r_min", "u_max", "goals"} <= set(t.files)
    out = capsys.readouterr().out
    assert "summary.json" in out and ("SUCCESS" in out or "FAILURE" in out)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--agents", "-1"], "--agents=-1"),
        (["--delay-prob", "1.5"], "--delay-prob=1.5"),
        (["--delay-prob", "0.2", "--max-delay", "40"], "--max-delay=40"),
        (["--method", "zz"], "--method='zz'"),
        (["--agents", "abc"], "--agents"),
    ],
)
def test_bad_options_one_line_exit_2(args, needle):
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "plan", *args], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr
    assert "allowed" in lines[0] or "Invalid value" in lines[0]
