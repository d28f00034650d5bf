"""A stranger's flood from the start of an open run (no --secure): a client with no credentials and
no run key joins the router before the setup and, through the setup, the start and the run, answers
every key it overhears with forged versions of what it heard (tests/integration/forge.py: every
counter moved to +10^12, -5 and +1 ahead of the newest it heard, senders spoofed to members and to
an unknown id, fields stringified, 8 MB payloads, garbage, halves, and the message replayed as it
was, seal and all), and declares liveliness tokens of members and strangers. For both kinds of run
(MPC and trajopt): no process dies, nothing stalls, every forged message that reaches a process is
dropped and counted as unsigned, forged, replayed or too large, and the executed result equals the
in-process run's (lock-step, zero delay); the recording gives the same summary."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from swarm.run.inproc import run_mpc, run_plan
from swarm.run.spec import RecedingHorizon, RunSpec
from tests.integration.forge import Forger
from tests.integration.util import finish, recomputed_summary, start_up

REFUSED = {"unsigned", "forged", "replayed", "too_large"}  # the only reasons a stranger's message may get


@pytest.mark.parametrize("kind", ["mpc", "trajopt"])
def test_a_strangers_flood_from_the_start_stops_nothing_and_changes_nothing(tmp_path, kind, capsys):
    run = f"flood-{kind}"
    if kind == "mpc":
        args = ["--agents", "3", "--time-limit", "0.3", "--admm-iters", "2", "--period-ms", "400", "--backend", "kinematic", "--seed", "2", "-q", "--solve-by", "off"]
    else:
        args = ["--scenario", "trajopt", "--agents", "3", "--iterations", "4", "--horizon", "12", "--period-ms", "600", "--seed", "2", "-q"]
    p, ep, out = start_up(tmp_path, run, *args)
    flood = Forger(ep, run)
    flood.t.start()
    try:
        rc = finish(p, 180)
    finally:
        flood.stop.set()
        flood.t.join(10)
    assert rc in (0, 1), p.text  # completed: no process died, no wait timed out
    s = json.loads((tmp_path / run / "summary.json").read_text())
    assert not s.get("failure"), s.get("failure")
    by_process = s["messages"]["rejected_by_process"]
    phases = {ph: sum(n for (q, _), n in flood.by_phase.items() if q == ph) for ph in ("setup", "start", "run")}
    with capsys.disabled():
        print(f"\n{kind} flood: {flood.total} forged messages, by phase {phases}, answering {dict(flood.heard)}; dropped by process and reason {by_process}")
    assert all(phases.values()), phases  # it reached the run at setup, at the start and mid-run
    assert flood.sent["replayed as is"] > 0 and flood.sent["spoofed src"] > 0 and flood.sent["8 MB"] > 0
    for who, reasons in by_process.items():
        assert set(reasons) <= REFUSED, (who, reasons)  # nothing a stranger sent got past the seal
    for who in ("up", "proxy", "recorder", "agent-0"):  # everyone it reached dropped and counted it
        assert {"unsigned", "forged", "replayed"} <= set(by_process.get(who, {})), (who, by_process)
    assert s["timings"]["late_iterations"] == 0, "an agent overran its period: too loaded to compare results"
    tr = np.load(tmp_path / run / "trajectories.npz")
    if kind == "mpc":
        ref = run_mpc(RecedingHorizon(scenario="circle", n_agents=3, method="da", delay=DelayConfig(0.0, 2, 0.0, 2), admm_iters=2, backend="kinematic",
                                      time_limit=0.3, safety=SafetyConfig(enabled=True)))
        assert tr["x"].shape == ref.x.shape and np.abs(ref.u).max() > 0.1
        assert max(np.abs(tr["x"] - ref.x).max(), np.abs(tr["u"] - ref.u).max()) <= 1e-6
    else:
        c = s["config"]
        ref = run_plan(RunSpec.from_dict({"one_shot": {k: c[k] for k in ("scenario", "admm", "delay", "iterations", "goal_tol")}}).schedule)
        assert abs(s["cost"] - ref.summary["cost"]) <= 1e-6 * max(1.0, abs(ref.summary["cost"]))
        np.testing.assert_allclose(tr["x"], ref.x, atol=1e-6, rtol=0)
    # the recording holds the run's messages only: its summary is the live one
    assert s["messages"]["recorded"] == s["messages"]["sent"]
    recomputed_summary(tmp_path / run, capsys)
