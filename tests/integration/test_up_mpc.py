"""`swarm up --scenario circle` end to end: the MPC tree (sim, agents, proxy, recorder) runs,
writes run.mcap + summary.json + trajectories.npz (+ the GIF), and leaves no process behind."""

from __future__ import annotations

import itertools
import json
import os

import numpy as np
from PIL import Image

from swarm.recorder.reader import summary_counts
from tests.integration.util import finish, parse_pids, pid_alive, start_up, wait_for


def test_circle_end_to_end_with_render(tmp_path):
    gif = tmp_path / "run.gif"
    p, _, out = start_up(tmp_path, "e2e", "--scenario", "circle", "--agents", "4", "--time-limit", "0.45", "--admm-iters", "3", "--period-ms", "120", "--render", str(gif), "--delay-prob", "0.3", "--seed", "1")
    rc = finish(p, 120)
    assert rc == 1, p.text  # six steps do not reach the antipodes: completed, goal not reached
    assert any(ln.startswith("FAILURE: circle da N=4") and "end: time limit" in ln for ln in p.lines), p.text
    pids = parse_pids(next(ln for ln in p.lines if ln.startswith("pids:")))
    assert {"sim", "proxy", "recorder", "agent-0", "agent-3"} <= set(pids)
    wait_for(lambda: not any(pid_alive(v) for v in pids.values()), 5, "every child gone")
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    for k in ("method", "seed", "scenario", "config", "success", "collisions", "min_separation", "makespan_s", "goal_errors", "cost", "primal_residual", "dual_residual", "staleness", "messages", "timings", "fallbacks", "reached"):
        assert k in s, k
    assert s["scenario"] == "circle" and s["steps"] == 6 and s["collisions"] == 0 and len(s["primal_residual"]) == 6
    assert s["staleness"]["max"] > 0  # the proxy delays agent messages (P=0.3)
    tr = np.load(os.path.join(out, "trajectories.npz"))
    assert tr["x"].shape == (4, 7, 4) and tr["u"].shape == (4, 6, 2) and str(tr["model"]) == "dubins"
    np.testing.assert_allclose(np.linalg.norm(tr["x"][:, -1, :2] - tr["goals"][:, :2], axis=1), s["goal_errors"], atol=1e-9)
    counts = summary_counts(os.path.join(out, "run.mcap"))
    assert sum(v for k, v in counts.items() if "/cmd/" in k) == 24 and counts["swarm/e2e/sim/state"] == 7
    assert s["messages"]["recorded"] == s["messages"]["sent"]
    # the MPC default bounds every solve at 0.65 T = 78 ms; how many hit it depends on the load
    assert 0 <= s["timings"]["capped_solves"] <= 4 * 6 * 3 and any("capped=" in ln for ln in p.lines), p.text
    # the CPU each process spent on the run, the agents' beside the runtime's own
    cpu = s["deploy"]["cpu_s"]
    assert {"agents", "proxy", "recorder", "sim", "supervisor"} <= set(cpu) and all(cpu[k] > 0 for k in ("agents", "sim", "supervisor")), cpu
    assert cpu["runtime_share"] == round(1 - cpu["agents"] / (cpu["agents"] + sum(v for k, v in cpu.items() if k not in ("agents", "runtime_share"))), 3)
    with Image.open(gif) as im:
        assert im.n_frames == 7  # drawn from the recording: the initial state and the 6 steps


def test_realtime_paces_to_the_control_period(tmp_path):
    p, _, out = start_up(tmp_path, "rt", "--agents", "4", "--time-limit", "0.45", "--admm-iters", "2", "--period-ms", "15", "--realtime", "--backend", "kinematic", "-q", "--solve-by", "0.02")
    rc = finish(p, 120)
    assert rc == 1, p.text
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    assert s["steps"] == 6 and s["timings"]["realtime"] is True
    # a 0.3 ms deadline: solves stop at it (OSQP's floor MIN_SOLVE_S) with their iterate; 4 agents x 2 iterations x 6 steps
    assert 0 < s["timings"]["capped_solves"] <= 48, s["timings"]
    assert any("capped=" in ln for ln in p.lines), p.text
    # a step is never shorter than dt of wall time (lock-step would take ~2 x 15 ms + lead)
    assert s["timings"]["mpc_step_ms_mean"] >= 74.9, s["timings"]
    assert s["missing_commands"] <= s["fallbacks"] <= 24


def test_a_lock_step_run_that_falls_behind_lengthens_its_period(tmp_path, capsys):
    """A 4 ms period no agent can keep: the supervisor lengthens it (announced, recorded), the sim's
    states carry the new period, and the summary recomputed from the recording says the same."""
    from swarm.core.wire import decode
    from swarm.recorder import iter_recording
    from tests.integration.util import recomputed_summary

    p, _, out = start_up(tmp_path, "adapt", "--agents", "3", "--time-limit", "2.25", "--admm-iters", "3", "--period-ms", "4", "--adapt-period",
                         "--backend", "kinematic", "-q", "--solve-by", "off")
    rc = finish(p, 180)
    assert rc in (0, 1), p.text
    s = json.loads((tmp_path / "adapt" / "summary.json").read_text())
    ch = s["deploy"]["period_changes"]
    assert ch and ch[0]["from_ms"] == 4 and ch[0]["to_ms"] == 10 and ch[0]["late"] > 0.1 * ch[0]["of"], ch
    assert all(b["from_ms"] == a["to_ms"] and b["step"] > a["step"] for a, b in itertools.pairwise(ch))
    assert any("period 4 ms -> 10 ms after step" in ln for ln in p.lines) and any(" -> " in ln and ln.startswith(("SUCCESS", "FAILURE")) for ln in p.lines), p.text
    envs = [(m.topic, decode(m.data, run="adapt", key=m.topic)) for m in iter_recording(os.path.join(out, "run.mcap")) if m.fmt == "envelope" and (m.topic.endswith("/control") or m.topic.endswith("/sim/state"))]
    periods = [e.payload["period_ns"] for t, e in envs if t.endswith("/control") and e.payload["cmd"] == "period"]
    assert [v / 1e6 for v in periods] == [c["to_ms"] for c in ch]
    by_step = {e.payload["step"]: e.payload["period_ns"] for t, e in envs if t.endswith("/sim/state")}
    # the states carry the periods in the order announced; the last change may come as the run
    # ends, after the sim's last state
    seq = [by_step[k] for k in sorted(by_step)]
    assert seq[0] == 4_000_000 and seq == sorted(seq) and set(seq) <= {4_000_000, *periods}, (seq, periods)
    assert set(periods[:-1]) <= set(seq), (seq, periods)
    first_new = min(k for k, v in by_step.items() if v == periods[0])
    assert first_new > ch[0]["step"]  # from a step after the window that asked for it
    _, again = recomputed_summary(tmp_path / "adapt", capsys)
    assert again["deploy"]["period_changes"] == ch
