"""Agent loss and rejoin (`swarm up --on-agent-loss continue`, `swarm agent --id K`).

In-process: a neighbour whose agent is gone is held to its fallback rollout (pinned copy, no
messages to or from it), holders leave it out, a node stops waiting for a peer once its roster
token goes. As processes on loopback (kinematic backend, 3 cars): kill -9 of an agent mid-run ->
the run goes to its end, the sim holds that robot in fallback (counted), the other agents keep
stepping, summary.json records the loss; restarting it with `swarm agent --id 1` -> it rejoins
and its commands are applied again. The default (abort) is tests/integration/test_up.py's kill -9 test.
"""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

from agent.horizon import build_agent, fallback_rollout, holders_of, neighbourhoods, rebase_agent
from agent.safety import SafetyConfig
from agent.node import AgentNode
from sim.scenarios.mpc import make_scenario
from swarm.cli import main as cli_main
from swarm.core.keys import ROUND_GL, ROUND_LG, roster_key
from swarm.core.lifecycle import ShutdownFlag
from swarm.core.transport import LoopbackHub
from swarm.core.wire import decode
from swarm.recorder import iter_recording
from swarm.run.spec import RecedingHorizon, RunSpec, SimOptions
from tests.integration.util import Proc, keyed, parse_pids, pid_alive, recomputed_summary, start_up, wait_for


# ---- in process -----------------------------------------------------------------------------------
def _circle(n=4, method="da"):
    cfg = RecedingHorizon(scenario="circle", n_agents=n, method=method, admm_iters=3, backend="kinematic", safety=SafetyConfig())
    sc = make_scenario("circle", n, 0)
    return cfg, sc, cfg.admm(sc)


@pytest.mark.parametrize("method", ["da", "fc"])
def test_a_lost_neighbour_is_held_to_its_fallback_and_gets_no_messages(method):
    cfg, sc, admm = _circle(method=method)
    st = sc.x0.copy()
    st[:, 3] = 1.0  # moving: the fallback (brake, no turn) differs from the zero-input guess
    nb = neighbourhoods(st, sc.model.pos_idx, 3)
    active = {0, 2, 3}  # robot 1's agent is gone
    hold = holders_of(nb, active)
    assert hold[1] == [1] and all(1 not in hold[i] for i in active)
    agents = {i: build_agent(i, sc, admm, st, nb, holders_of(nb), sc.goals[i]) for i in active}
    for i, a in agents.items():
        rebase_agent(a, sc, 0, st, nb[i], hold[i], sc.goals[i], frozenset(j for j in nb[i][1:] if j not in active))
    for t in range(3):
        for phase in ("local_update", "global_update"):
            out = [m for a in agents.values() for m in getattr(a, phase)(t)]
            assert out or phase == "global_update"
            assert {m.dst for m in out} <= active and {m.src for m in out} <= active
            for m in out:
                agents[m.dst].receive(m)
        for a in agents.values():
            a.dual_update(t)
            s = a.end_iteration()
            assert a.last_ok
            assert len(s.stale_gl) == (len(a.nbrs) - 2)  # the pinned neighbour's data is no message: not in the staleness
    xf, uf = fallback_rollout(sc.model, st[1], sc.K)
    assert xf[-1, 3] == 0.0 and np.abs(xf[:, 2] - st[1, 2]).max() == 0.0  # brakes to a stop, heading kept
    for a in agents.values():
        c = a.index[1]
        assert np.abs(a.X[c] - xf).max() < 2e-3, (a.id, np.abs(a.X[c] - xf).max())
        assert np.abs(a.U[c] - uf).max() < 2e-3
    # robot 1's agent is back: the next re-base frees the copy slot again (model's input box)
    a = agents[0]
    if method == "da":
        rebase_agent(a, sc, 3, st, nb[0], holders_of(nb)[0], sc.goals[0])
        assert a.pinned == frozenset()
        assert a.z_stamp[a.index[1]] == 2  # a returning neighbour starts afresh, like a new one
        a.local_update(3)
        assert np.abs(a.U[a.index[1]] - uf).max() > 1e-2  # no longer held


def test_a_node_stops_waiting_for_a_peer_whose_token_went():
    cfg, sc, _ = _circle()
    hub = LoopbackHub()
    node = AgentNode(hub.bus(), "loss", 0, ShutdownFlag(install=False))
    node.open()
    node.setup({"config": RunSpec(cfg, SimOptions()).to_dict(), "n_agents": 4})
    a = node.agent
    fresh = lambda: (a.fresh(ROUND_LG, 0, node.dead), a.fresh(ROUND_GL, 0, node.dead))
    peers = [j for j in a.holders if j != 0]
    assert peers and fresh() == (False, False)
    for j in peers:  # some peers' messages are in, one peer's token goes
        a.c_stamp[a.hindex[j]] = 0
        a.z_stamp[a.index[j]] = 0
    gone = peers[0]
    a.c_stamp[a.hindex[gone]] = a.z_stamp[a.index[gone]] = -1
    a.c_stamp[a.hindex[0]] = a.z_stamp[0] = 0  # own link
    assert fresh() == (False, False)
    peer = hub.bus()
    peer.token(roster_key("loss", gone))
    peer.close()  # its token goes
    node.pump(0)  # the roster change is handled on the node's thread
    assert gone in node.dead and fresh() == (True, True)
    peer = hub.bus()
    peer.token(roster_key("loss", gone))
    node.pump(0)
    assert gone not in node.dead and fresh()[0] is False


def test_continue_is_refused_for_trajopt(capsys):
    assert cli_main(["up", "--scenario", "trajopt", "--on-agent-loss", "continue"]) == 2
    err = capsys.readouterr().err
    assert "--on-agent-loss='continue'" in err and "MPC" in err
    assert cli_main(["up", "--on-agent-loss", "maybe"]) == 2


# ---- processes ------------------------------------------------------------------------------------
KEYED = keyed()  # the run key of these runs, so that a rejoining agent can be given it


def _up(tmp_path, run: str, *args: str) -> tuple[Proc, str, str]:
    # 3 cars (2 cores shared with other work: more processes make most iterations late and the
    # planner, not the loss handling, the subject), kinematic; --cmd-timeout 20: a sim that waited for a dead robot's command would take
    # 20 s for that step, which the step-time assertions below (and the deadlines) would catch
    return start_up(tmp_path, run, "--agents", "3", "--backend", "kinematic", "--admm-iters", "2", "--period-ms", "100", "--cmd-timeout", "20", "--on-agent-loss", "continue", *args, env=KEYED)


def _read(out: str, run: str):
    return [(m.topic, decode(m.data, run=run, key=m.topic)) for m in iter_recording(os.path.join(out, "run.mcap")) if m.fmt == "envelope"]


def _step_of(line: str) -> int:
    return int(line.split(" at step ")[1].split(":")[0])


def _kill_agent_1(p: Proc) -> tuple[dict, int]:
    pids = parse_pids(p.wait_line("pids:", 60))
    p.wait_line("step 10/", 60)  # the run is under way (step 10 of its total)
    os.kill(pids["agent-1"], signal.SIGKILL)
    lost_at = _step_of(p.wait_line("agent 1 lost at step", 15))
    return pids, lost_at


def _common_checks(out: str, run: str, s: dict, lost_at: int):
    al = s["agent_loss"]
    assert al["robots_lost"] == [1]
    lost = [e for e in al["events"] if e["event"] == "lost"]
    assert len(lost) == 1 and lost[0]["robot"] == 1 and abs(lost[0]["step"] - lost_at) <= 1
    held = al["steps_held_in_fallback"]["1"]
    assert held >= 1 and s["fallbacks_by_robot"][1] >= held
    assert s["timings"]["mpc_step_ms_p95"] < 5000, s["timings"]  # nobody waited out the 20 s command timeout
    dep = s["deploy"]["agent_loss"]
    assert dep["policy"] == "continue" and dep["events"][0]["agent"] == 1 and "SIGKILL" in dep["events"][0]["cause"]
    m = s["messages"]
    # the dead life's messages are counted from its last report; what it sent after that (its
    # iteration cut short by the kill: at most one iteration's copies, k=2) is the rest
    assert m["sent_by_lost_lives"] == dep["events"][0]["sent_reported"] > 0
    assert 0 <= m["recorded_not_reported_sent"] <= 4, m
    # lost in flight: forwarded to agent 1 after its last report, until its peers pinned it (the
    # rest of the step it died in: 2 iterations x 2 peers x (copy + consensus), and the cut one)
    assert 0 <= m["forwarded_not_reported_received"] <= 12, m
    print(f"messages: {m}")
    msgs = _read(out, run)
    I = 2
    for i in (0, 2):  # the other agents kept stepping after the kill
        its = [e.payload["t"] for _, e in msgs if e.kind == "metrics" and e.src == i]
        assert max(its) >= (lost_at + 5) * I, (i, max(its), lost_at)
    return msgs


def test_kill_9_with_continue_holds_the_robot_in_fallback_and_completes(tmp_path, capsys):
    run = "loss"
    p, ep, out = _up(tmp_path, run, "--time-limit", "2.25")  # 30 steps
    pids: dict = {}
    try:
        pids, lost_at = _kill_agent_1(p)
        rc = p.wait(90)
        wait_for(lambda: not any(pid_alive(v) for v in pids.values()), 5, "every child gone")
    finally:
        p.kill_tree(list(pids.values()))
    assert rc == 1, p.text  # completed; robot 1 stopped short of its goal: not a success
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    assert s["end"] == "time limit" and s["steps"] == 30 and s["collisions"] == 0
    msgs = _common_checks(out, run, s, lost_at)
    al = s["agent_loss"]
    assert al["not_rejoined"] == [1] and s["deploy"]["agent_loss"]["not_rejoined"] == [1]
    held = al["steps_held_in_fallback"]["1"]
    assert 30 - lost_at - 1 <= held <= 30 - lost_at + 1
    # the sim applied the fallback to robot 1 from its loss to the end (brake, zero turn rate)
    tr = np.load(os.path.join(out, "trajectories.npz"))
    u1 = tr["u"][1, lost_at + 1 :]
    assert np.all(u1[:, 1] == 0.0) and np.all(u1[:, 0] <= 0.0)
    assert tr["x"][1, -1, 3] == pytest.approx(0.0, abs=1e-9)  # and it came to a stop
    # no agent sent a copy to robot 1 after its loss was in a published state
    states = [e.payload for _, e in msgs if e.kind == "state"]
    first_out = min(st["step"] for st in states if 1 not in st.get("active", [1]))
    to1 = [e.it for _, e in msgs if e.kind == "copy" and e.dst == 1]
    assert not to1 or max(to1) < first_out * 2, (max(to1), first_out)
    assert "agent 1 lost at step" in p.text and "agent loss: robots lost [1]" in p.text
    recomputed_summary(tmp_path / run, capsys)  # the agent-lost ending: replay gives the same summary


def test_killed_agent_rejoins_and_its_commands_are_applied_again(tmp_path):
    run = "rejoin"
    p, ep, out = _up(tmp_path, run, "--time-limit", "4.5")  # 60 steps; ends earlier if all reach their goals
    joiner = None
    pids: dict = {}
    try:
        pids, lost_at = _kill_agent_1(p)
        joiner = Proc(["-m", "swarm.cli", "agent", "--connect", ep, "--run", run, "--id", "1"], env=KEYED)
        back_at = _step_of(p.wait_line("agent 1 rejoined at step", 60))
        rc = p.wait(90)
        assert joiner.wait(30) == rc, joiner.text  # a joined agent exits with the run's verdict
        wait_for(lambda: not any(pid_alive(v) for v in pids.values()), 5, "every child gone")
    finally:
        p.kill_tree(list(pids.values()))
        if joiner is not None:
            joiner.kill_tree()
    assert rc in (0, 1), p.text
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    assert s["end"] in ("done", "time limit") and s["collisions"] == 0
    msgs = _common_checks(out, run, s, lost_at)
    al = s["agent_loss"]
    kinds = [(e["robot"], e["event"]) for e in al["events"]]
    assert kinds == [(1, "lost"), (1, "token_back"), (1, "rejoined")], kinds
    assert al["not_rejoined"] == [] and s["deploy"]["agent_loss"]["not_rejoined"] == []
    held = al["steps_held_in_fallback"]["1"]
    assert held <= back_at - lost_at + 1
    # the rejoined agent's commands: `join` (fallback) for every state that did not count it in
    # yet (one, or two when the sim published the next state before the join arrived), then
    # planned ones that the sim applied
    cmds = {e.payload["step"]: e.payload for _, e in msgs if e.kind == "cmd" and e.src == 1}
    joins = sorted(k for k, c in cmds.items() if c.get("join"))
    assert joins and lost_at < joins[0] and joins[-1] <= back_at and joins == list(range(joins[0], joins[-1] + 1)), (joins, lost_at, back_at)
    assert len(joins) <= 3
    after = {k: c for k, c in cmds.items() if k > joins[-1] and c["ok"]}
    assert len(after) >= 5, sorted(cmds)
    tr = np.load(os.path.join(out, "trajectories.npz"))
    sc = make_scenario("circle", 3, 0)
    for k, c in after.items():
        np.testing.assert_allclose(tr["u"][1, k], np.clip(c["u"], sc.model.u_min, sc.model.u_max), atol=1e-12)
    # its iteration counter is the run's: metrics of the new life start at the rejoin step's iterations
    its = sorted(e.payload["t"] for _, e in msgs if e.kind == "metrics" and e.src == 1 and e.payload["t"] >= joins[0] * 2)
    assert its and its[0] >= (joins[-1] + 1) * 2
    assert s["timings"]["iterations_done"]["1"] == len(its)  # the final is the new life's
