"""Hostile input on a running MPC `swarm up` (kinematic Dubins circle, 3 agents, zero delay): an
attacker session publishes bad commands to the sim (cmd/0), bad sim states to the agents and the
supervisor (sim/state) and bad control messages to everyone. Each is dropped with the reason this
file predicts, counted per process in summary.json; no process crashes, and the executed
trajectories equal the in-process swarm/mpc.py::run_mpc to 1e-6 (lock-step, periods with slack).
Also the sim's command window on its own (sim/node.py FUTURE_SLACK / MAX_AGE)."""

from __future__ import annotations

import json
import os

import numpy as np

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from sim.node import FUTURE_SLACK, MAX_AGE, SimNode
from sim.scenarios.mpc import make_scenario
from swarm.cli import main as cli_main
from swarm.core.keys import SIM, cmd_key, sim_state_key
from swarm.core.lifecycle import ShutdownFlag
from swarm.core.seal import KEY_ENV
from swarm.core.wire import Shapes, Stamper, decode, encode
from swarm.run.inproc import run_mpc
from swarm.run.spec import RecedingHorizon
from tests.integration.test_fuzz import (
    FORGED,
    Attack,
    _attack_when,
    _check_recorded,
    _check_rejections,
    _env,
    _pack,
    control_attacks,
)
from tests.integration.util import keyed, start_up

N, SEED, T_LIMIT, ITERS = 3, 2, 0.3, 2


def cmd_attacks(a: Attack, run: str, K: int, nx: int, nu: int) -> int:
    """Commands to the sim on cmd/0; returns how many decode without shapes (the recorder tallies
    them apart, under agent 0's incarnation FORGED)."""
    key = cmd_key(run, 0)
    good = {"u": np.zeros(nu), "x": np.zeros((K + 1, nx)), "t": 0.0, "step": 0, "ok": True}
    mk = lambda p, src=0, r=run: Stamper(r, src).make("cmd", "sim", 1, p)
    nan_u = _env(mk(good))
    nan_u["payload"]["u"]["data"] = np.array([np.nan] + [0.0] * (nu - 1)).tobytes()
    dup = 0
    for _ in range(5):
        a.add("not msgpack", key, a.garbage(), sim="malformed", recorder="malformed")
    for _ in range(3):
        a.add("wrong shape", key, mk({**good, "u": np.zeros(nu + 1)}), sim="shape")
        a.add("wrong plan shape", key, mk({**good, "x": np.zeros((K - 3, nx))}), sim="shape")
        a.add("NaN u", key, _pack(nan_u), sim="non_finite", recorder="non_finite")
        a.add("step far in the future", key, mk({**good, "step": 10**6}), sim="future")
        a.add("step far in the past", key, mk({**good, "step": -100}), sim="stale")
        a.add("no step", key, mk({k: v for k, v in good.items() if k != "step"}), sim="schema")
        a.add("spoofed src", key, mk(good, src=1), sim="key", recorder="key")  # robot 1's command on robot 0's key
        a.add("wrong run", key, mk(good, r=run + "x"), sim="run", recorder="run")
        dup += 5
    return dup


def state_attacks(a: Attack, run: str, n: int, nx: int, agents: list[str]) -> int:
    """Sim states to the agents (and the supervisor) on sim/state; returns how many decode without
    shapes (tallied under the sim's incarnation FORGED)."""
    key = sim_state_key(run)
    x = np.zeros((n, nx))
    good = {"x": x, "t": 0.0, "step": 1, "goals": x, "done": False, "epoch_ns": 0, "active": list(range(n))}
    mk = lambda p, src=SIM, r=run: Stamper(r, src).make("state", "all", 1, p)
    nan_x = _env(mk(good))
    nan_x["payload"]["x"]["data"] = np.where(np.arange(n * nx) == 3, np.nan, 0.0).tobytes()
    to = lambda reason, **more: {ag: reason for ag in agents} | more
    dup = 0
    for _ in range(5):
        a.add("not msgpack", key, a.garbage(), **to("malformed", up="malformed", recorder="malformed"))
    for _ in range(3):
        a.add("wrong robot count", key, mk({**good, "x": np.zeros((n + 1, nx)), "goals": np.zeros((n + 1, nx))}), **to("shape", up="shape"))
        a.add("NaN x", key, _pack(nan_x), **to("non_finite", up="non_finite", recorder="non_finite"))
        a.add("step far in the future", key, mk({**good, "step": 10**6}), **to("future", up="future"))
        a.add("step far in the past", key, mk({**good, "step": -100}), **to("stale", up="stale"))
        a.add("spoofed src", key, mk(good, src="notsim"), **to("key", up="key", recorder="key"))
        a.add("wrong run", key, mk(good, r=run + "x"), **to("run", up="run", recorder="run"))
        dup += 3
    return dup


def test_mpc_run_under_attack_drops_and_counts_everything_result_unchanged(tmp_path):
    run = "fuzzmpc"
    env = keyed()
    p, ep, out = start_up(tmp_path, run, "--scenario", "circle", "--agents", str(N), "--backend", "kinematic", "--admm-iters", str(ITERS), "--period-ms", "600", "--time-limit", str(T_LIMIT), "--seed", str(SEED), env=env)
    sc = make_scenario("circle", N, SEED)
    K, nx, nu = sc.K, sc.model.nx, sc.model.nu
    a = Attack(run, seed=11, key=env[KEY_ENV])
    agents = [f"agent_{i}" for i in range(N)]
    dup_cmd = cmd_attacks(a, run, K, nx, nu)
    dup_state = state_attacks(a, run, N, nx, agents)
    control_attacks(a, run, agents + ["proxy", "recorder", "sim"])
    try:
        # once every agent has its first state (the window's anchor) and the run is mid-step
        _attack_when(ep, run, p, sim_state_key(run), lambda e: e.kind == "state" and e.payload["step"] >= 1 and not e.payload["done"], a)
        rc = p.wait(120)
    finally:
        p.kill_tree()
    assert rc in (0, 1), p.text  # completed (1: a few steps do not reach the goals)
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    _check_rejections(s, a)
    _check_recorded(out, a)
    seq = s["messages"]["seq"]
    real = {w: v for w, v in seq["per_source"].items() if "#" not in w}
    assert sum(v["missing"] for v in real.values()) == 0 and seq["duplicates"] == 0, seq
    assert seq["per_source"][f"0#{FORGED}"]["received"] == dup_cmd and seq["per_source"][f"sim#{FORGED}"]["received"] == dup_state, seq
    assert s["end"] == "time limit" and s["fallbacks"] == 0 and s["missing_commands"] == 0
    # at zero delay any staleness is a missed phase deadline: the machine was too loaded to compare
    assert s["timings"]["late_iterations"] == 0 and s["staleness"]["max"] == 0, (s["timings"], s["staleness"])
    ref = run_mpc(RecedingHorizon(scenario="circle", n_agents=N, method="da", delay=DelayConfig(0.0, 2, 0.0, SEED), admm_iters=ITERS, backend="kinematic", time_limit=T_LIMIT,
                                  safety=SafetyConfig(enabled=True)))  # swarm up's default
    tr = np.load(os.path.join(out, "trajectories.npz"))
    assert tr["x"].shape == ref.x.shape and ref.x.shape[1] == s["steps"] + 1 >= 4
    assert np.abs(ref.u).max() > 0.1  # the cars move: not a comparison of zeros
    err = max(np.abs(tr["x"] - ref.x).max(), np.abs(tr["u"] - ref.u).max())
    assert err <= 1e-6, err
    again = tmp_path / "again.json"
    assert cli_main(["replay", os.path.join(out, "run.mcap"), "--summary-out", str(again)]) == 0
    assert json.loads(again.read_text()) == s
    print("MPC attack:", dict(a.sent), "->", {k: dict(v) for k, v in a.expect.items()}, f"max |dx|,|du| vs run_mpc {err:.2g}")


def test_sim_cmd_window():
    """A command is taken for steps now-MAX_AGE .. now+FUTURE_SLACK of the sim; outside it is dropped
    as stale / future and never applied; lock-step applies exactly this step's command."""
    run, n = "win", 2
    node = SimNode(None, run, ShutdownFlag(install=False))
    node.n, node.shapes = n, Shapes(40, 4, 2, n=n)

    class _At:  # the stepper as far as the window needs it
        step = 40

    node.stepper = _At()
    node.opts = type("O", (), {"realtime": False})()

    def cmd(i: int, step: int, u: float):
        env = decode(encode("cmd", run, i, "sim", 1, 1, {"u": np.array([u, 0.0]), "t": 0.0, "step": step, "ok": True}), run=run, key=cmd_key(run, i))
        node._handle(("cmd", env), None)

    now = _At.step
    for step in (now - MAX_AGE - 1, now - MAX_AGE, now, now + FUTURE_SLACK, now + FUTURE_SLACK + 1, 10**9, -5):
        cmd(0, step, float(step))
    assert node.rejected.as_dict() == {"stale": 2, "future": 2}
    assert sorted(node.cmds[0]) == [now - MAX_AGE, now, now + FUTURE_SLACK] and node.received == 3
    u, ok, safety = node._cmd_for(0, now, {})
    assert ok and u[0] == now and safety is None  # this step's command, not the newest; sent without the filter
    assert sorted(node.cmds[0]) == [now + FUTURE_SLACK] and node.late_cmds == 1  # the old one: never applied, counted late
    assert node._cmd_for(1, now, {}) is None  # no command: the fallback


def test_forged_setups_are_dropped_counted_and_the_real_one_taken(tmp_path):
    """Setups with an invalid config (a forged supervisor or another build) reach an agent and the
    sim before the real one: both drop them, count them ("setup"), take the real one and run."""
    import subprocess
    import sys
    import threading

    import zenoh

    from swarm.core.keys import SUPERVISOR, control_key
    from swarm.core.transport import router_config
    from swarm.run.spec import RunSpec, SimOptions
    from tests.integration.util import REPO, free_port, wait_for

    run, ep = "forgedsetup", f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(router_config(ep))
    events: list = []
    lock = threading.Lock()

    def on(sample) -> None:
        with lock:
            events.append(decode(sample.payload.to_bytes(), run=run, key=str(sample.key_expr)))

    def of(kind: str, src) -> list:
        with lock:
            return [e.payload for e in events if e.kind == kind and str(e.src) == str(src)]

    router.declare_subscriber(f"swarm/{run}/metrics/*", on)
    roster: set = set()
    router.liveliness().declare_subscriber(f"swarm/{run}/roster/*", lambda s: roster.add(str(s.key_expr).rsplit("/", 1)[-1]), history=True)
    env = dict(os.environ, PYTHONPATH=str(REPO), OPENBLAS_NUM_THREADS="1")
    procs, logs = [], []
    for name, mod, extra in (("agent", "agent.node", ["--id", "0"]), ("sim", "sim.node", [])):
        logs.append(open(tmp_path / f"{name}.log", "wb"))
        procs.append(subprocess.Popen([sys.executable, "-m", mod, "--connect", ep, "--run", run, "--parent-pid", str(os.getpid()), *extra], stdout=logs[-1], stderr=subprocess.STDOUT, env=env, cwd=REPO))
    up = Stamper(run, SUPERVISOR)
    put = lambda body: router.put(control_key(run), up.make("control", "all", -1, body))
    try:
        wait_for(lambda: {"0", "sim"} <= roster, 60, "the agent and the sim on the roster")
        mpc = RecedingHorizon(scenario="circle", n_agents=2, backend="kinematic", time_limit=0.15, admm_iters=1, delay=DelayConfig(0.0, 2, 0.0, 0), safety=SafetyConfig())
        real = RunSpec(mpc, SimOptions(cmd_timeout_s=0.5, lead_ms=1.0)).to_dict()
        rh = real["receding_horizon"]
        forged = [{"receding_horizon": {**rh, "scenario": "nowhere"}}, {"receding_horizon": {**rh, "bogus": 1}}, {"receding_horizon": {**rh, "admm_iters": -3}, "sim": real["sim"]}]
        for c in forged:  # one session, in order: every receiver sees the forged ones first
            put({"cmd": "setup", "config": c, "n_agents": 2})
        put({"cmd": "setup", "config": real, "n_agents": 2})
        ready = lambda: all(any(p["state"] == "ready" for p in of("status", w)) for w in ("0", "sim"))
        wait_for(lambda: ready() or any(p.poll() is not None for p in procs), 60, "the agent and the sim ready")
        assert ready(), [open(tmp_path / f"{n}.log").read() for n in ("agent", "sim")]
        assert not any(p["state"] == "error" for w in ("0", "sim") for p in of("status", w))
        put({"cmd": "start", "epoch_ns": 0, "period_ns": 20_000_000, "iterations": 1, "phases": [0.7, 0.9], "n_agents": 2})
        wait_for(lambda: of("sim_final", SIM) and of("final", 0), 60, "the sim's and the agent's finals")
        sim_rej, agent_rej = of("sim_final", SIM)[0]["rejected"], of("final", 0)[0]["rejected"]
        assert sim_rej.get("setup") == agent_rej.get("setup") == len(forged), (sim_rej, agent_rej)
        m = of("sim_final", SIM)[0]["metrics"]
        assert m["steps"] == 2 and m["sim_messages"]["received_cmds"] == 2, m  # the real setup ran: 2 steps, agent 0 commanded both
        put({"cmd": "stop"})
        assert [p.wait(timeout=20) for p in procs] == [0, 0]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=5)
        router.close()
        for f in logs:
            f.close()
