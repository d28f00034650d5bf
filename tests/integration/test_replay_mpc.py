"""The recording tools on receding-horizon (MPC) runs: three tiny `swarm up` runs (circle, warehouse,
drones; kinematic sim, started together), then inspect, the summary round trip against the live
summary.json, plots, GIF, the Foxglove scene built from sim/state + cmd, and hostile messages.
"""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from swarm.cli import main as cli_main
from swarm.core.wire import Stamper
from swarm.recorder import McapRecorder, iter_recording
from swarm.recorder.log import read_log
from swarm.recorder.scene import SCENE_TOPIC, SceneBuilder
from swarm.recorder.summary import summarize
from swarm.replay.plots import plot_names
from tests.integration.util import envelopes, recomputed_summary, up_side_by_side

COMMON = ["--admm-iters", "2", "--period-ms", "60", "--delay-prob", "0.5", "--seed", "1", "--backend", "kinematic", "-q"]
RUNS = {
    "circle": ["--agents", "3", "--time-limit", "0.3"],
    "warehouse": ["--agents", "2", "--time-limit", "0.225"],
    "drones": ["--agents", "2", "--time-limit", "0.15"],
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    outs = up_side_by_side(tmp_path_factory.mktemp("mpcrec"), {f"m{sc}": ["--scenario", sc, *args, *COMMON] for sc, args in RUNS.items()}, 60)
    return {sc: outs[f"m{sc}"] for sc in RUNS}


@pytest.mark.parametrize("sc", list(RUNS))
def test_summary_round_trip(runs, sc, capsys):
    d = runs[sc]
    live, again = recomputed_summary(d, capsys)
    # the numbers are the recording's: checked here against the raw envelopes
    envs = envelopes(d / "run.mcap", f"m{sc}")
    states = [e.payload for t, _, e in envs if t.endswith("/sim/state")]
    fin = next(e.payload for _, _, e in envs if e.kind == "sim_final")
    np.testing.assert_array_equal(np.stack([s["x"] for s in states], axis=1), fin["x"])  # the state stream is what executed
    pos = [0, 1, 2] if sc == "drones" else [0, 1]
    p = fin["x"][:, 1:, pos]
    dist = np.linalg.norm(p[:, None] - p[None, :], axis=-1) + np.where(np.eye(len(p), dtype=bool)[..., None], np.inf, 0)
    assert again["min_separation"] == pytest.approx(dist.min(), rel=1e-12)
    assert again["steps"] == len(states) - 1 and states[-1]["done"] and again["end"] == states[-1]["reason"]
    I = 2
    metrics = {(e.src, e.payload["t"]): e.payload for _, _, e in envs if e.kind == "metrics"}
    n = len(states[0]["x"])
    for s, pr in enumerate(again["primal_residual"]):
        vals = [metrics[(i, s * I + I - 1)]["primal"] for i in range(n) if (i, s * I + I - 1) in metrics]  # a late agent skips iterations
        assert pr == (pytest.approx(np.sqrt(sum(v * v for v in vals)), rel=1e-12) if vals else None)
    assert again["messages"]["states_recorded"] == len(states) and again["messages"]["commands_recorded"] == sum(1 for _, _, e in envs if e.kind == "cmd")
    assert again["pids"] == live["pids"] and {"sim", "proxy", "recorder", "supervisor"} <= set(again["pids"])


def test_inspect(runs, capsys):
    d = runs["circle"]
    live = json.loads((d / "summary.json").read_text())
    assert cli_main(["inspect", str(d / "run.mcap")]) == 0
    text = capsys.readouterr().out
    assert "config    circle MPC  da  N=3  dubins" in text and "seed      1" in text
    assert f"success   {live['success']}  (end: {live['end']}" in text and f"{live['steps']} steps" in text
    assert cli_main(["inspect", str(d / "run.mcap"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["config"]["scenario"] == "circle" and r["config"]["method"] == "da" and r["seed"] == 1
    assert r["success"] == live["success"] and r["outcome"]["steps"] == live["steps"]
    assert r["outcome"]["min_separation"] == live["min_separation"] and r["outcome"]["makespan_s"] == live["makespan_s"]
    k = r["kinds"]
    assert k["state"] == live["messages"]["states_recorded"] and k["cmd"] == live["messages"]["commands_recorded"] and k["sim_final"] == 1


@pytest.mark.parametrize("sc", ["circle", "drones"])
def test_plots_and_gif(runs, sc, tmp_path, capsys):
    from PIL import Image

    d = runs[sc]
    assert cli_main(["replay", str(d / "run.mcap"), "--plot", str(tmp_path / "plots"), "--render", str(tmp_path / "run.gif")]) == 0
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(f"{n}.png" for n in plot_names(True))
    live = json.loads((d / "summary.json").read_text())
    with Image.open(tmp_path / "run.gif") as im:
        assert im.n_frames == live["steps"] + 1  # one frame per sim state
    with Image.open(tmp_path / "plots" / "trajectories.png") as im:
        assert im.size[0] > (1000 if sc == "drones" else 600)  # drones: top-down beside the altitude plot


def test_foxglove_scene_from_sim_state_and_cmd(runs):
    d = runs["warehouse"]
    run = "mwarehouse"
    envs = envelopes(d / "run.mcap", run)
    with open(d / "run.mcap", "rb") as fh:
        scenes = [(m.log_time, u) for _, _, m, u in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[SCENE_TOPIC])]
    assert scenes
    last_t = scenes[-1][0]
    robots, plans, goals, scenery = {}, {}, None, None
    for _, u in scenes:
        for e in u.entities:
            kind, _, i = e.id.partition("/")
            if kind == "robot":
                robots[int(i)] = e
            elif kind == "plan":
                plans[int(i)] = e
            elif kind == "goals":
                goals = e
            elif kind == "scenery":
                scenery = e
    # the newest state and commands logged before the last scene update: the recorder's scene shows them
    st = [e.payload for t, lt, e in envs if t.endswith("/sim/state") and lt <= last_t][-1]
    cmds = {e.src: e.payload for _, lt, e in envs if e.kind == "cmd" and lt <= last_t}
    shown = {e.src: e.payload for _, lt, e in envs if e.kind in ("cmd", "final") and lt <= last_t}  # at the end: the agent's last own plan
    assert sorted(robots) == [0, 1] and sorted(plans) == sorted(cmds) == [0, 1]
    for i, e in robots.items():
        c = e.cylinders[0]
        np.testing.assert_allclose([c.pose.position.x, c.pose.position.y], st["x"][i, :2], atol=1e-9)
        yaw = 2 * np.arctan2(c.pose.orientation.z, c.pose.orientation.w)
        assert np.cos(yaw - st["x"][i, 2]) == pytest.approx(1.0, abs=1e-9)
    for i, e in plans.items():
        np.testing.assert_allclose([[q.x, q.y] for q in e.lines[0].points], shown[i]["x"][:, :2], atol=1e-9)
    np.testing.assert_allclose([[s.pose.position.x, s.pose.position.y] for s in goals.spheres], st["goals"][:, :2], atol=1e-9)
    assert scenery is not None and len(scenery.cubes) == 2  # the warehouse's conveyor belts


def test_scene_follows_changing_goals():
    """Goals come from the sim's states: when the warehouse hands out a new goal, the scene's goals move."""
    run = "g"
    sb = SceneBuilder(run)
    up, sim = Stamper(run, "up"), Stamper(run, "sim")
    conf = {"mpc": {"scenario": "warehouse", "n_agents": 2, "backend": "kinematic"}, "sim": {}}
    sb.feed(f"swarm/{run}/control", up.make("control", "all", -1, {"cmd": "setup", "config": conf, "n_agents": 2}), 0)
    x = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]])
    g1 = np.array([[3.5, 1.0, 0.0, 0.0], [-3.5, 1.0, 0.0, 0.0]])
    g2 = g1.copy()
    g2[0, :2] = [-3.5, -2.0]
    out = []
    for s, g in enumerate([g1, g1, g2]):
        out += sb.feed(f"swarm/{run}/sim/state", sim.make("state", "all", s, {"x": x, "t": 0.075 * s, "step": s, "goals": g, "done": False}), (s + 1) * 200_000_000)
    out += sb.flush(10**10)
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    goal_sets = [[(p.pose.position.x, p.pose.position.y) for p in e.spheres] for v in out for e in SceneUpdate.FromString(v.data).entities if e.id == "goals"]
    assert goal_sets[-1] == [tuple(v) for v in g2[:, :2]] and tuple(g1[0, :2]) in goal_sets[-2]
    assert sb.ignored == 0


def _hostile_copy(src: Path, dst: Path, run: str) -> int:
    """The recording with bad messages mixed in: each decodes or not, none makes sense. Returns how many."""
    rec = McapRecorder(dst, run)
    msgs = list(iter_recording(src))
    t_end = msgs[-1].log_time
    sim, agent = Stamper(run, "sim"), Stamper(run, 0)
    bad = [
        (f"swarm/{run}/sim/state", b"\x93not-an-envelope"),  # not msgpack that decodes to an envelope
        (f"swarm/{run}/sim/state", sim.make("state", "all", 1, {"x": np.zeros((7, 4)), "t": 0.1, "step": 1})),  # seven robots in a 3-robot run
        (f"swarm/{run}/sim/state", sim.make("state", "all", 1, {"x": np.zeros(4), "t": 0.1, "step": 1})),  # a single robot's state
        (f"swarm/{run}/metrics/sim", sim.make("metrics", "up", 1, {"t": 1, "primal": 1.0, "dual": 1.0, "stale_gl": [], "stale_gl_src": [], "stale_lg": [], "stale_lg_src": [], "solve_ms": [], "rho": [], "compute_ms": 0.0, "comm_ms": 0.0, "wait_ms": 0.0, "late": False, "skipped": 0, "sent": 0, "received": 0})),  # metrics from "sim"
        (f"swarm/{run}/cmd/7", Stamper(run, 7).make("cmd", "sim", 1, {"u": np.zeros(2), "t": 0.0, "step": 1, "ok": True})),  # robot 7 of 3
        (f"swarm/{run}/cmd/0", agent.make("cmd", "sim", 1, {"u": np.zeros(2), "x": np.zeros((3, 4)), "t": 0.0, "step": 1, "ok": True})),  # a 3-knot plan
        (f"swarm/{run}/metrics/sim", sim.make("sim_final", "up", -1, {"x": np.zeros((3, 2, 4)), "u": np.zeros((3, 1, 2)), "goals": np.zeros((1, 3, 4)), "metrics": {"no": "steps"}, "rejected": {}})),
        (f"swarm/{run}/control", msgpack.packb({"v": 1, "kind": "control"})),
    ]
    for k, m in enumerate(msgs):
        if m.fmt != "viz":
            rec.add(m.topic, m.data, m.log_time, fmt=m.fmt)
        if k == len(msgs) // 2:
            for j, (topic, data) in enumerate(bad):
                rec.add(topic, data, m.log_time + j, fmt="envelope")
    rec.finish()
    assert t_end > 0
    return len(bad)


def test_hostile_messages_are_skipped_and_counted(runs, tmp_path, capsys):
    d = runs["circle"]
    src, dst = d / "run.mcap", tmp_path / "hostile.mcap"
    n_bad = _hostile_copy(src, dst, "mcircle")
    log = read_log(dst)
    assert sum(log.skipped.values()) == n_bad - 1  # the 3-knot cmd decodes and counts; only its plan is not drawn
    clean = summarize(read_log(src))
    again = summarize(log)
    for k in ("success", "steps", "min_separation", "primal_residual", "staleness", "goal_errors"):
        assert again[k] == clean[k], k
    assert cli_main(["inspect", str(dst)]) == 0
    assert "skipped" in capsys.readouterr().out
    assert cli_main(["replay", str(dst), "--summary", "--plot", str(tmp_path / "p"), "--render", str(tmp_path / "h.gif")]) == 0
    assert f"skipped {n_bad - 1} recorded messages" in capsys.readouterr().err
    # the scene builder rebuilt offline over the hostile file skips them too
    sb = SceneBuilder("mcircle")
    for m in iter_recording(dst):
        if m.fmt != "viz":
            sb.feed(m.topic, m.data, m.log_time, m.fmt)
    assert sb.ignored >= 5
