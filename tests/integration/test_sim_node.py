"""The sim process and MPC agents as real processes on loopback.

A lock-step run with zero delay and every iteration on time executes exactly what the
in-process runtime (swarm/mpc.py::run_mpc) does; a robot without a command gets its
fallback, counted; bad state / cmd messages are dropped and counted, never crash a process.
Small runs only (4 cars, a few steps).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import numpy as np
import pytest
import zenoh

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from sim.scenarios.mpc import make_scenario
from swarm.core.keys import SUPERVISOR, cmd_key, control_key, sim_state_key
from swarm.core.transport import client_config, router_config
from swarm.core.wire import Stamper, decode, encode
from swarm.recorder import iter_recording
from swarm.run.inproc import run_mpc
from swarm.run.spec import RecedingHorizon, RunSpec, SimOptions
from tests.integration.util import REPO, finish, free_port, start_up, wait_for


@pytest.mark.parametrize("backend", ["kinematic", "pybullet"])
def test_lock_step_zero_delay_equals_run_mpc(tmp_path, backend):
    # at zero delay any staleness is a missed phase deadline: the machine was too loaded to
    # compare, so the run is repeated once with a longer period (the result must not depend on it)
    for attempt, period in enumerate(("1000", "3000")):
        run = f"mpceq-{backend}-{attempt}"
        p, _, out = start_up(tmp_path, run, "--agents", "4", "--time-limit", "0.3", "--admm-iters", "2", "--period-ms", period, "--backend", backend, "--seed", "2", "-q", "--solve-by", "off")
        rc = finish(p, 120)
        assert rc in (0, 1), p.text  # 1: four steps do not reach the goals; the run completed
        s = json.loads(open(os.path.join(out, "summary.json")).read())
        if s["timings"]["late_iterations"] == 0 and s["staleness"]["max"] == 0:
            break
    assert s["timings"]["late_iterations"] == 0 and s["staleness"]["max"] == 0, (s["timings"], s["staleness"])
    assert s["timings"]["capped_solves"] == 0  # off: every solve ran to its end, as in-process
    ref = run_mpc(RecedingHorizon(scenario="circle", n_agents=4, method="da", delay=DelayConfig(0.0, 2, 0.0, 2), admm_iters=2, backend=backend, time_limit=0.3, safety=SafetyConfig(enabled=True)))
    tr = np.load(os.path.join(out, "trajectories.npz"))
    assert tr["x"].shape == ref.x.shape == (4, 5, 4)
    err = max(np.abs(tr["x"] - ref.x).max(), np.abs(tr["u"] - ref.u).max())
    print(f"multi-process vs run_mpc ({backend}): max |dx|, |du| = {err:.3g}")
    assert err <= 1e-6, err
    assert np.abs(ref.u).max() > 0.1  # the cars do move: the comparison is not of zeros
    assert s["fallbacks"] == ref.summary["fallbacks"] == 0
    assert s["steps"] == 4 and s["end"] == "time limit" and s["success"] is False
    assert s["messages"]["recorded"] == s["messages"]["sent"] > 0
    assert s["messages"]["commands_recorded"] == 16 and s["messages"]["states_recorded"] == 5
    cmds = [decode(m.data, run=run, key=m.topic) for m in iter_recording(os.path.join(out, "run.mcap")) if "/cmd/" in m.topic]
    assert sorted((int(e.src), e.payload["step"]) for e in cmds) == [(i, k) for i in range(4) for k in range(4)]
    assert all(e.it == 2 * e.payload["step"] + 1 for e in cmds)  # the step's last global iteration
    assert all(e.payload["x"].shape == (41, 4) for e in cmds)


def test_safety_filter_deployed_equals_in_process(tmp_path):
    """FC-Opt on the 8-car circle at zero delay collides at 2.5 s without the filter; with it, in
    the agent processes of `swarm up` (its default), the deployed lock-step run applies exactly the
    commands the in-process run's filter gives, interventions included."""
    ref_off = run_mpc(RecedingHorizon(scenario="circle", method="fc", delay=DelayConfig(0.0, 2, 0.0, 0), backend="kinematic", time_limit=3.0, safety=SafetyConfig()))
    assert ref_off.summary["collisions"] > 0  # the comparison is of a run the filter has to save
    ref = run_mpc(RecedingHorizon(scenario="circle", method="fc", delay=DelayConfig(0.0, 2, 0.0, 0), backend="kinematic", time_limit=3.0, safety=SafetyConfig(enabled=True)))
    assert ref.summary["collisions"] == 0 and ref.summary["safety"]["interventions"] > 20
    # on a loaded machine a message can reach its agent after the phase that was to use it (the
    # agents count those): that run is staler than in-process, and the next attempt gives the
    # network more time
    for attempt, period in enumerate(("200", "600", "1500")):
        p, _, out = start_up(tmp_path, f"safety-eq-{attempt}", "--method", "fc", "--time-limit", "3", "--period-ms", period, "--backend", "kinematic", "--seed", "0", "-q", "--solve-by", "off")
        rc = finish(p, 240)
        assert rc in (0, 1), p.text
        s = json.loads(open(os.path.join(out, "summary.json")).read())
        if s["timings"]["late_iterations"] == 0 and s["timings"]["late_messages"] == 0:
            break
    assert s["timings"]["late_iterations"] == 0 and s["timings"]["late_messages"] == 0, s["timings"]
    # FC's staleness is its own (a new neighbour's last prediction may be steps old), the same in
    # both runtimes when every message came in time
    assert s["staleness"]["histogram"] == ref.summary["staleness"]["histogram"], (s["staleness"], ref.summary["staleness"])
    tr = np.load(os.path.join(out, "trajectories.npz"))
    err = max(np.abs(tr["x"] - ref.x).max(), np.abs(tr["u"] - ref.u).max())
    print(f"deployed vs in-process with the safety filter: max |dx|, |du| = {err:.3g}; interventions {s['safety']['interventions']} vs {ref.summary['safety']['interventions']}")
    assert tr["x"].shape == ref.x.shape and err <= 1e-6, err
    sd, sr = s["safety"], ref.summary["safety"]
    for k in ("filtered", "interventions", "brakes", "interventions_by_robot", "deadlocks"):
        assert sd[k] == sr[k], k
    assert s["collisions"] == 0 and "safety=" in p.text and "interventions" in p.text
    cmds = [decode(m.data, run=f"safety-eq-{attempt}", key=m.topic) for m in iter_recording(os.path.join(out, "run.mcap")) if "/cmd/" in m.topic]
    changed = [e for e in cmds if e.payload.get("safety") == "filter"]
    assert len(changed) == sum(1 for e in cmds if e.payload.get("safety") in ("filter", "brake")) - sd["brakes"] and changed
    assert all(not np.array_equal(e.payload["u"], e.payload["u_nom"]) for e in changed)


class _Router:
    """The test plays the supervisor (and some robots): a router session, a sim child."""

    def __init__(self, tmp_path, run: str) -> None:
        self.run, self.ep = run, f"tcp/127.0.0.1:{free_port()}"
        self.session = zenoh.open(router_config(self.ep))
        self.up = Stamper(run, SUPERVISOR)
        self.events: list = []
        self.lock = threading.Lock()
        self.session.declare_subscriber(f"swarm/{run}/metrics/sim", self._on)
        self.session.declare_subscriber(sim_state_key(run), self._on)
        self.roster: set[str] = set()
        self.session.liveliness().declare_subscriber(f"swarm/{run}/roster/*", lambda s: self.roster.add(str(s.key_expr).rsplit("/", 1)[-1]), history=True)
        env = dict(os.environ, PYTHONPATH=str(REPO))
        self.log = open(tmp_path / "sim.log", "wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "sim.node", "--connect", self.ep, "--run", run, "--parent-pid", str(os.getpid())], stdout=self.log, stderr=subprocess.STDOUT, env=env, cwd=REPO)

    def _on(self, sample) -> None:
        env = decode(sample.payload.to_bytes(), run=self.run, key=str(sample.key_expr))
        with self.lock:
            self.events.append(env)

    def kinds(self, kind: str) -> list:
        with self.lock:
            return [e for e in self.events if e.kind == kind]

    def control(self, cmd: str, **kw) -> None:
        self.session.put(control_key(self.run), self.up.make("control", "all", -1, {"cmd": cmd, **kw}))

    def close(self) -> None:
        try:
            self.control("stop")
            self.proc.wait(timeout=10)
        except Exception:
            self.proc.kill()
            self.proc.wait(timeout=5)
        finally:
            self.session.close()
            self.log.close()


def test_missing_command_gets_the_fallback_and_bad_messages_are_counted(tmp_path):
    """Robots 0-2 are played by the test (one of them also sends garbage), robot 3 holds a
    roster token but never commands: the sim waits the timeout, brakes robot 3, counts it."""
    run = "simfb"
    r = _Router(tmp_path, run)
    try:
        wait_for(lambda: "sim" in r.roster, 30, "the sim on the roster")
        robots = [zenoh.open(client_config(r.ep)) for _ in range(4)]
        tokens = [s.liveliness().declare_token(f"swarm/{run}/roster/{i}") for i, s in enumerate(robots)]
        mpc = RecedingHorizon(scenario="circle", n_agents=4, backend="kinematic", time_limit=0.225, admm_iters=1, delay=DelayConfig(0.0, 2, 0.0, 0), safety=SafetyConfig())
        wait_for(lambda: {"0", "1", "2", "3"} <= r.roster, 10, "the robots' tokens")
        r.control("setup", config=RunSpec(mpc, SimOptions(cmd_timeout_s=0.3, lead_ms=1.0)).to_dict(), n_agents=4)
        wait_for(lambda: any(e.payload["state"] == "ready" for e in r.kinds("status")), 30, "the sim ready")
        r.control("start", epoch_ns=0, period_ns=10_000_000, iterations=1, phases=[0.7, 0.9], n_agents=4)
        st = [Stamper(run, i) for i in range(4)]
        u_sent = np.array([[0.5, 0.3], [1.0, -0.2], [0.2, 0.0]])
        answered = set()
        while not r.kinds("sim_final"):
            wait_for(lambda: r.kinds("sim_final") or any(e.payload["step"] not in answered and not e.payload["done"] for e in r.kinds("state")), 20, "a state")
            for e in r.kinds("state"):
                k = e.payload["step"]
                if k in answered or e.payload["done"]:
                    continue
                answered.add(k)
                x = np.zeros((41, 4))
                for i in range(3):
                    robots[i].put(cmd_key(run, i), st[i].make("cmd", "sim", k, {"u": u_sent[i], "x": x, "t": e.payload["t"], "step": k, "ok": True}))
                if k == 0:  # garbage from robot 0: wrong shape, NaN, another robot's key, not msgpack
                    robots[0].put(cmd_key(run, 0), st[0].make("cmd", "sim", k, {"u": np.zeros(3), "t": 0.0, "step": k, "ok": True}))
                    robots[0].put(cmd_key(run, 0), st[0].make("cmd", "sim", k, {"u": np.array([np.nan, 0.0]), "t": 0.0, "step": k, "ok": True}))
                    robots[0].put(cmd_key(run, 1), st[0].make("cmd", "sim", k, {"u": np.zeros(2), "t": 0.0, "step": k, "ok": True}))
                    robots[0].put(cmd_key(run, 2), b"\x93not an envelope")
            wait_for(lambda: r.kinds("sim_final") or any(e.payload["step"] not in answered for e in r.kinds("state")), 20, "the next state")
        fin = r.kinds("sim_final")[0].payload
        m = fin["metrics"]
        assert m["steps"] == 3
        assert m["fallbacks"] == m["missing_commands"] == 3  # robot 3, every step
        assert fin["rejected"] == {"shape": 1, "non_finite": 1, "key": 1, "malformed": 1}, fin["rejected"]
        sc = make_scenario("circle", 4, 0)
        x, u = fin["x"], fin["u"]
        for k in range(3):
            np.testing.assert_allclose(u[:3, k], u_sent, atol=0)
            np.testing.assert_allclose(u[3, k], sc.model.fallback(x[3, k]), atol=1e-12)
        np.testing.assert_allclose(x[:, 0], sc.x0, atol=1e-12)
        for t in tokens:
            t.undeclare()
        for s in robots:
            s.close()
    finally:
        r.close()


def test_agent_drops_bad_state_messages(tmp_path):
    """Bad sim states reach a real agent process: each is dropped and counted in its final."""
    run = "badstate"
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(router_config(ep))
    finals: list = []
    router.declare_subscriber(f"swarm/{run}/metrics/0", lambda s: finals.append(decode(s.payload.to_bytes(), run=run, key=str(s.key_expr))))
    roster: set = set()
    router.liveliness().declare_subscriber(f"swarm/{run}/roster/*", lambda s: roster.add(str(s.key_expr).rsplit("/", 1)[-1]), history=True)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    log = open(tmp_path / "agent.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "agent.node", "--connect", ep, "--run", run, "--id", "0", "--parent-pid", str(os.getpid())], stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO)
    try:
        wait_for(lambda: "0" in roster, 30, "the agent on the roster")
        up, sim, fake = Stamper(run, SUPERVISOR), Stamper(run, "sim"), Stamper(run, "notsim")
        mpc = RecedingHorizon(scenario="circle", n_agents=4, backend="kinematic", delay=DelayConfig(0.0, 2, 0.0, 0), safety=SafetyConfig())
        put = lambda k, d: router.put(k, d)
        wait_for(lambda: (put(control_key(run), up.make("control", "all", -1, {"cmd": "setup", "config": RunSpec(mpc, SimOptions()).to_dict(), "n_agents": 4})) or True)
                 and any(e.kind == "status" and e.payload["state"] == "ready" for e in finals), 60, "the agent ready", )
        put(control_key(run), up.make("control", "all", -1, {"cmd": "start", "epoch_ns": 0, "period_ns": 10_000_000, "iterations": 10, "phases": [0.7, 0.9], "n_agents": 4}))
        x = np.zeros((4, 4))
        key = sim_state_key(run)
        good = {"x": x, "t": 0.0, "step": 0, "goals": x, "done": False, "epoch_ns": 0}
        put(key, sim.make("state", "all", 0, {**good, "x": np.zeros((3, 4))}))  # shape
        put(key, sim.make("state", "all", 0, {**good, "goals": np.full((4, 4), np.inf)}))  # non-finite
        put(key, fake.make("state", "all", 0, good))  # not from the sim
        put(key, sim.make("state", "all", 0, {"x": x, "t": 0.0}))  # no step / goals
        put(key, encode("state", "otherrun", "sim", "all", 0, 1, good))  # another run
        put(key, sim.make("state", "all", 0, {**good, "done": True}))  # the run is over: the agent reports and stops
        wait_for(lambda: any(e.kind == "final" for e in finals), 30, "the agent's final")
        fin = next(e for e in finals if e.kind == "final").payload
        assert fin["rejected"] == {"shape": 1, "non_finite": 1, "key": 1, "schema": 1, "run": 1}, fin["rejected"]
        assert fin["iterations"] == 0
        put(control_key(run), up.make("control", "all", -1, {"cmd": "stop"}))
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        router.close()
        log.close()
