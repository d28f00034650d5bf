"""The scene builder on synthetic envelopes: sim state wins over plans for poses, plans otherwise;
the plot channels carry the metrics' numbers (the offline rebuild of a live run: tests/integration/test_replay.py)."""

from __future__ import annotations

import json

import numpy as np
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from agent.admm import ADMMConfig
from agent.messages import ConsensusMsg
from bridge.delay import DelayConfig
from sim.scenarios.trajopt import CircleSwapConfig
from swarm.core.keys import SUPERVISOR, control_key, metrics_key, out_key, state_key
from swarm.core.wire import Stamper
from swarm.recorder.scene import SCENE_TOPIC, SceneBuilder, agent_topic, link_topic
from swarm.run.spec import OneShot, RunSpec

RUN = "scene"


def _robots(msgs) -> dict[int, tuple[float, float]]:
    out = {}
    for m in msgs:
        if m.topic == SCENE_TOPIC:
            for e in SceneUpdate.FromString(m.data).entities:
                if e.id.startswith("robot/"):
                    p = e.cylinders[0].pose.position
                    out[int(e.id.split("/")[1])] = (p.x, p.y)
    return out


def test_poses_from_sim_state_when_present_else_from_plans():
    plan = OneShot(scenario=CircleSwapConfig(n_agents=2, K=6), admm=ADMMConfig(d_max=0), delay=DelayConfig(0.0, 0, 0.0, 0))
    up, a0, a1, sim = Stamper(RUN, SUPERVISOR), Stamper(RUN, 0), Stamper(RUN, 1), Stamper(RUN, "sim")
    rng = np.random.default_rng(0)
    z0, z1 = rng.normal(size=(7, 4)), rng.normal(size=(7, 4))
    b = SceneBuilder(RUN, scene_period_ns=0)
    msgs = []
    feed = [
        (control_key(RUN), up.make("control", "all", -1, {"cmd": "setup", "config": RunSpec(plan).to_dict(), "n_agents": 2})),
        (out_key(RUN, 0, 1, "gl"), a0.message(ConsensusMsg(0, 1, 0, z0, np.zeros((6, 2))))),
        (out_key(RUN, 1, 0, "gl"), a1.message(ConsensusMsg(1, 0, 0, z1, np.zeros((6, 2))))),
    ]
    for k, (key, data) in enumerate(feed):
        msgs += b.feed(key, data, 1_000 + k)
    assert _robots(msgs) == {0: tuple(z0[0, :2]), 1: tuple(z1[0, :2])}
    xs = np.array([3.0, -2.0, 0.5, 0.0])
    msgs = b.feed(state_key(RUN, 0), sim.make("state", 0, 0, {"x": xs, "t": 0.1}), 2_000)
    msgs += b.feed(out_key(RUN, 0, 1, "gl"), a0.message(ConsensusMsg(0, 1, 1, z1, np.zeros((6, 2)))), 3_000)
    assert _robots(msgs)[0] == (3.0, -2.0)  # the observed state, not the newer plan


def test_plot_channels_carry_the_metrics():
    plan = OneShot(scenario=CircleSwapConfig(n_agents=3, K=6), admm=ADMMConfig(d_max=2), delay=DelayConfig(0.5, 2, 0.0, 0))
    b = SceneBuilder(RUN)
    b.feed(control_key(RUN), Stamper(RUN, SUPERVISOR).make("control", "all", -1, {"cmd": "setup", "config": RunSpec(plan).to_dict(), "n_agents": 3}), 0)
    out = []
    for i in range(3):
        nb = [j for j in range(3) if j != i]
        p = {"t": 0, "primal": 1.0 + i, "dual": 0.1 * i, "stale_gl": [i, 0], "stale_gl_src": nb, "stale_lg": [0, 0], "stale_lg_src": nb,
             "solve_ms": [2.0, 3.0], "rho": [0.1, 0.1 / (1 + i), 0.1], "compute_ms": 9.0, "comm_ms": 1.0, "wait_ms": 2.0, "late": False, "skipped": 0, "sent": 4, "received": 4}
        out += b.feed(metrics_key(RUN, i), Stamper(RUN, i).make("metrics", SUPERVISOR, 0, p), 10 + i)
    by = {m.topic: json.loads(m.data) for m in out if m.encoding == "json"}
    assert by[agent_topic(2)]["solve_ms"] == 5.0 and by[agent_topic(2)]["primal"] == 3.0
    assert by[link_topic(2, 0)] == {"it": 0, "rho": 0.1 / 3, "staleness": 2}  # rho[1] belongs to the first other agent
    assert by[link_topic(2, 1)]["staleness"] == 0
    res = by["/viz/residuals"]
    assert res["primal"] == np.sqrt(1 + 4 + 9) and res["agents"] == 3
