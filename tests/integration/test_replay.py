"""`swarm replay / inspect` on one real deployed run (3 agents, delays): the summary recomputed from the
MCAP equals the live one, the Foxglove channels agree with the raw messages, plots and GIF are written,
republishing puts every recorded envelope back on Zenoh, inspect's counts (from the summary section)
equal a full scan's, and `--foxglove` serves the /viz channels to a WebSocket client.
"""

from __future__ import annotations

import json
import threading
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from sim.scenarios.trajopt import circle_swap
from swarm.cli import main as cli_main
from swarm.core.transport import router_config
from swarm.recorder import iter_recording
from swarm.recorder.scene import SCENE_TOPIC, SceneBuilder, staleness_color
from swarm.run.spec import OneShot, RunSpec
from tests.integration.util import Proc, envelopes, foxglove_scenes, free_port, recomputed_summary, wait_for

RUN = "replay"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rec") / RUN
    args = ["--agents", "3", "--iterations", "5", "--horizon", "12", "--period-ms", "500", "--delay-prob", "0.5", "--max-delay", "2", "--seed", "3"]
    p = Proc(["-m", "swarm.cli", "up", "--listen", f"tcp/127.0.0.1:{free_port()}", "--run", RUN, "--out", str(out), *args])
    try:
        rc = p.wait(90)
    except Exception:
        p.kill_tree()
        raise
    assert rc in (0, 1), p.text
    return out


def test_summary_round_trip(run_dir, capsys):
    live, again = recomputed_summary(run_dir, capsys)
    # and the numbers are the recording's, computed here independently from the raw envelopes
    envs = envelopes(run_dir / "run.mcap", RUN)
    metrics = {(e.src, e.payload["t"]): e.payload for _, _, e in envs if e.kind == "metrics"}
    for t, pr in enumerate(again["primal_residual"]):
        assert pr == pytest.approx(np.sqrt(sum(metrics[(i, t)]["primal"] ** 2 for i in range(3))), rel=1e-12)
    stale = [v for m in metrics.values() for v in m["stale_gl"] + m["stale_lg"]]
    assert again["staleness"]["histogram"] == {str(k): c for k, c in sorted(Counter(stale).items())}
    assert again["messages"]["recorded"] == sum(1 for t, _, _ in envs if "/out/" in t)
    assert again["pids"] == live["pids"] and len(again["pids"]) == 3 + 3


def test_scene_channels_match_the_raw_messages(run_dir):
    envs = envelopes(run_dir / "run.mcap", RUN)
    setup = next(e.payload for _, _, e in envs if e.kind == "control" and e.payload["cmd"] == "setup")
    plan = RunSpec.from_dict(setup["config"], expect=OneShot).schedule
    starts = circle_swap(plan.scenario, seed=plan.seed).x0[:, :2]
    with open(run_dir / "run.mcap", "rb") as fh:
        scenes = [(m.log_time, d) for _, _, m, d in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[SCENE_TOPIC])]
    assert scenes
    robots, links = {}, None
    for t, upd in scenes:
        for e in upd.entities:
            if e.id.startswith("robot/"):
                robots[int(e.id.split("/")[1])] = e
            if e.id == "links":
                links = (t, e)
    assert sorted(robots) == [0, 1, 2]
    for i, e in robots.items():  # trajectory optimisation: a robot stands at its start while the swarm plans
        c = e.cylinders[0]
        np.testing.assert_allclose([c.pose.position.x, c.pose.position.y], starts[i], atol=1e-9)
        assert c.size.x == pytest.approx(plan.scenario.r_min)
    # the last link lines carry the staleness of the last metrics logged before that scene update
    t_links, ent = links
    last: dict = {}
    for _, lt, e in envs:
        if e.kind == "metrics" and lt <= t_links:
            for j, d in zip(e.payload["stale_gl_src"], e.payload["stale_gl"]):
                last[(e.src, j)] = d
    assert len(ent.lines) == len(last) == 6
    want = sorted(staleness_color(d) for d in last.values())
    got = sorted((round(ln.color.r, 6), round(ln.color.g, 6), round(ln.color.b, 6)) for ln in ent.lines)
    np.testing.assert_allclose(got, want, atol=1e-6)
    # rebuilding the channels offline from the raw ones gives what the recorder wrote live
    # (the recorder flushes a last scene at its own shutdown time if entities were still pending)
    b = SceneBuilder(RUN)
    rebuilt = [(v.topic, v.log_time, v.data) for m in iter_recording(run_dir / "run.mcap") if m.fmt != "viz" for v in b.feed(m.topic, m.data, m.log_time, m.fmt)]
    live = [(m.topic, m.log_time, m.data) for m in iter_recording(run_dir / "run.mcap") if m.fmt == "viz"]
    pending = bool(b.dirty)
    assert len(rebuilt) > 20 and sorted(rebuilt) == sorted(live[:-1] if pending else live)


def test_inspect_plots_and_gif(run_dir, capsys, tmp_path):
    assert cli_main(["inspect", str(run_dir / "run.mcap"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    live = json.loads((run_dir / "summary.json").read_text())
    assert r["run"] == RUN and r["seed"] == 3 and r["config"]["method"] == "da" and r["config"]["n_agents"] == 3
    assert r["success"] == live["success"]
    assert r["kinds"]["final"] == 3 and r["kinds"]["metrics"] == 15
    assert r["raw_messages"] == live["messages"]["recorded_total"] and r["viz_messages"] > 0
    assert cli_main(["replay", str(run_dir / "run.mcap"), "--plot", str(tmp_path / "plots"), "--render", str(tmp_path / "run.gif")]) == 0
    names = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert names == sorted(f"{n}.png" for n in ("trajectories", "separation", "residuals", "rho", "staleness", "solve_time"))
    from PIL import Image

    with Image.open(tmp_path / "run.gif") as im:
        assert im.n_frames == 13  # K + 1 knots of the exported plan


def test_republish_puts_every_envelope_back(run_dir, capsys):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    got: Counter = Counter()
    lock = threading.Lock()

    def on(sample):
        with lock:
            got[str(sample.key_expr)] += 1

    want = Counter(m.topic for m in iter_recording(run_dir / "run.mcap") if m.fmt == "envelope")
    with zenoh.open(router_config(ep)) as s:
        sub = s.declare_subscriber(f"swarm/{RUN}/**", on)
        assert cli_main(["replay", str(run_dir / "run.mcap"), "--republish", "--connect", ep, "--speed", "50"]) == 0
        wait_for(lambda: sum(got.values()) >= sum(want.values()), 10, "the republished messages")
        sub.undeclare()
    assert got == want
    assert f"republished {sum(want.values())} messages" in capsys.readouterr().out


def test_from_to_cuts_by_log_time(run_dir, capsys):
    from swarm.recorder.log import read_log
    from swarm.recorder.reader import open_recording

    rec = open_recording(run_dir / "run.mcap")
    envs = envelopes(run_dir / "run.mcap", RUN)
    t_metrics = sorted(lt for _, lt, e in envs if e.kind == "metrics")
    lo, hi = t_metrics[3], t_metrics[9]  # a window holding metrics 3..8 (log-time order)
    log = read_log(run_dir / "run.mcap", lo, hi)
    assert sum(len(m) for m in log.metrics.values()) == 6
    assert log.schedule.scenario.n_agents == 3  # the setup before the window still counts
    # the CLI takes seconds from the start of the recording and rejects an empty window
    a, b = (lo - rec.start_ns) / 1e9, (hi - rec.start_ns) / 1e9
    assert cli_main(["replay", str(run_dir / "run.mcap"), "--plot", str(run_dir / "cut"), "--from", f"{a:.9f}", "--to", f"{b:.9f}"]) == 0
    assert cli_main(["replay", str(run_dir / "run.mcap"), "--plot", str(run_dir / "cut"), "--from", "3", "--to", "2"]) == 2
    assert "--to" in capsys.readouterr().err


def test_inspect_counts_equal_a_full_scan(run_dir, capsys):
    """inspect reads no message through; its counts are checked against every message counted here."""
    import msgpack

    topics, kinds, times = Counter(), Counter(), []
    for m in iter_recording(run_dir / "run.mcap"):
        topics[m.topic] += 1
        times.append(m.log_time)
        if m.fmt == "envelope":
            kinds[msgpack.unpackb(m.data, raw=False, strict_map_key=False)["kind"]] += 1
        else:
            kinds[{"liveliness": "liveliness", "arrival": "arrival"}.get(m.fmt) or "viz:" + m.topic.split("/")[2]] += 1
    assert cli_main(["inspect", str(run_dir / "run.mcap"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["read"] == "summary" and r["kinds_from"] == "recorder"
    assert {c["topic"]: c["count"] for c in r["channels"]} == topics
    assert r["kinds"] == dict(sorted(kinds.items()))
    assert r["messages"] == len(times) and r["duration_s"] == pytest.approx((max(times) - min(times)) / 1e9, abs=1e-9)
    assert sum(v["messages"] for v in r["channel_groups"].values()) == len(times)


def test_replay_serves_the_viz_channels_to_a_foxglove_client(run_dir):
    viz = Counter(m.topic for m in iter_recording(run_dir / "run.mcap") if m.fmt == "viz")
    port = free_port()
    p = Proc(["-m", "swarm.cli", "replay", str(run_dir / "run.mcap"), "--foxglove", "--foxglove-port", str(port), "--speed", "20"])
    try:
        robots = lambda got: {e.id for _, _, u in got for e in u.entities if e.id.startswith("robot/")} == {"robot/0", "robot/1", "robot/2"}
        chans, got = foxglove_scenes(port, 30, until=robots)
        assert p.wait(30) == 0, p.text  # the client closed: the replay ends
    finally:
        p.kill_tree()
    assert set(chans) == set(viz)  # every /viz channel of the file, advertised from the start
    assert chans[SCENE_TOPIC]["encoding"] == "protobuf" and chans[SCENE_TOPIC]["schemaName"] == "foxglove.SceneUpdate"
    assert all(sid == 1 for sid, _, _ in got) and all(len(u.entities) >= 1 for _, _, u in got)
    recorded = {m.log_time for m in iter_recording(run_dir / "run.mcap") if m.topic == SCENE_TOPIC}
    assert {t for _, t, _ in got} <= recorded  # each frame carries its message's recorded log time
    assert any(ln.startswith("served ") and "/viz messages on ws://localhost:" in ln for ln in p.lines), p.text
