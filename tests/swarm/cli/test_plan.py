"""`swarm plan`: outputs in the docs/architecture.md §7 format, one MPC run in this process equal
to the engine's, and one-line errors for bad options."""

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
    s = json.loads((tmp_path / "summary.json").read_text())
    assert rc == (0 if s["success"] else 1)  # the exit codes of swarm up
    assert SUMMARY_KEYS <= set(s)
    assert s["method"] == "da" and s["seed"] == 3 and len(s["primal_residual"]) == 2
    assert set(s["staleness"]) == {"mean", "p95", "max", "histogram", "beyond_d_max", "beyond_d_max_share"}  # as a deployed run's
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
        (["--scenario", "drones", "--iterations", "3"], "--iterations=3"),
        (["--scenario", "circle", "--neighbourhood", "3"], "--neighbourhood=3"),
        (["--safety", "on"], "--safety='on'"),
        (["--admm-iters", "4"], "--admm-iters=4"),
        (["--scenario", "warehouse", "--method", "central"], "--method='central'"),
        (["--scenario", "circle", "--time-limit", "0"], "--time-limit=0"),
        (["--scenario", "circle", "--delay-prob", "0.3", "--max-delay", "0"], "--max-delay=0"),
        (["--scenario", "moon"], "--scenario"),
    ],
)
def test_bad_options_one_line_exit_2(args, needle):
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "plan", *args], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr
    assert "allowed" in lines[0] or "Invalid value" in lines[0]


def test_plan_mpc_is_the_in_process_run_with_the_filter_on_by_default(tmp_path, capsys):
    """`swarm plan --scenario circle`: FC-Opt's 8-car swap at zero delay collides with --safety off
    and not with the default (on); each run's files hold exactly what run_mpc computes."""
    from agent.safety import SafetyConfig
    from bridge.delay import DelayConfig
    from swarm.run.inproc import run_mpc
    from swarm.run.spec import RecedingHorizon

    common = ["plan", "--scenario", "circle", "--method", "fc", "--backend", "kinematic", "--time-limit", "3"]
    assert main([*common, "--safety", "off", "--out", str(tmp_path / "off")]) == 1  # a collision: FAILURE, exit 1
    assert main([*common, "--out", str(tmp_path / "on")]) == 1  # 3 s do not bring them home: FAILURE at the time limit
    out = capsys.readouterr().out
    assert "end: collision" in out and "safety=off" in out and "end: time limit" in out and " interventions" in out
    off, on = (json.loads((tmp_path / m / "summary.json").read_text()) for m in ("off", "on"))
    assert off["collisions"] > 0 and off["safety"]["filtered"] == 0
    assert on["collisions"] == 0 and on["min_separation"] >= 0.5 and on["safety"]["interventions"] > 20
    cfg = RecedingHorizon(scenario="circle", n_agents=8, method="fc", delay=DelayConfig(0.0, 2, 0.0, 0), backend="kinematic", time_limit=3.0, safety=SafetyConfig(enabled=True))
    ref = run_mpc(cfg)
    t = np.load(tmp_path / "on" / "trajectories.npz")
    np.testing.assert_array_equal(t["x"], ref.x)
    np.testing.assert_array_equal(t["u"], ref.u)
    np.testing.assert_array_equal(t["goals_per_step"], ref.goals)
    assert str(t["model"]) == "dubins" and {"dt", "r_min", "u_max", "goals"} <= set(t.files)
    assert on["safety"]["interventions"] == ref.summary["safety"]["interventions"] and on["steps"] == ref.summary["steps"]
