"""`swarm up` as real processes on loopback: the recording is complete and consistent, zero delay
reproduces the engine, joining works, and the tree goes down cleanly on a kill -9 or a Ctrl-C.

Every run uses its own free port and a small problem (K=12..20, 3-4 agents) to stay fast.
"""

from __future__ import annotations

import json
import re
import os
import signal
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from bridge.delay import DelayModel
from swarm.cli import main as cli_main
from swarm.core.wire import decode
from swarm.recorder import iter_recording
from swarm.recorder.reader import arrival, summary_counts
from swarm.run.inproc import run_plan
from swarm.run.spec import RunSpec
from tests.integration.util import Proc, finish, free_port, parse_pids, pid_alive, start_up, wait_for


def _read(out: str, run: str):
    """Every envelope of the recording, decoded and validated, with its topic."""
    msgs = []
    for m in iter_recording(os.path.join(out, "run.mcap")):
        if m.fmt == "envelope":
            msgs.append((m.topic, decode(m.data, run=run, key=m.topic)))
    return msgs


def _config(out: str):
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    c = s["config"]
    return s, RunSpec.from_dict({"one_shot": {k: c[k] for k in ("scenario", "admm", "delay", "iterations", "goal_tol")}}).schedule


def test_zero_delay_lock_step_equals_engine(tmp_path):
    run = "lock"
    p, _, out = start_up(tmp_path, run, "--agents", "4", "--iterations", "4", "--horizon", "20", "--period-ms", "700")
    rc = finish(p, 90)
    assert rc in (0, 1), p.text  # 1 = the (short) plan itself failed; the run completed
    s, plan = _config(out)
    ref = run_plan(plan)
    tr = np.load(os.path.join(out, "trajectories.npz"))
    assert tr["x"].shape == ref.x.shape
    np.testing.assert_allclose(tr["x"], ref.x, atol=1e-6, rtol=0)
    np.testing.assert_allclose(tr["u"], ref.u, atol=1e-6, rtol=0)
    assert s["timings"]["late_iterations"] == 0
    msgs = _read(out, run)
    finals = {e.src: e.payload for t, e in msgs if e.kind == "final"}
    n_out = sum(1 for t, e in msgs if "/out/" in t)
    assert len(finals) == 4
    assert n_out == sum(f["sent"] for f in finals.values()) == 4 * 4 * 3 * 2
    assert s["messages"]["recorded"] == s["messages"]["sent"] == n_out
    # decisions are not published unless asked (replay recomputes them); the proxy's counters say
    assert not any(e.kind == "decision" for t, e in msgs)
    assert s["messages"]["forwarded_by_proxy"] == n_out and s["messages"]["delayed_by_proxy"] == 0
    pids = s["pids"]
    assert len(set(pids.values())) == len(pids) == 4 + 3  # 4 agents, proxy, recorder, supervisor


def _expected_staleness(delivered: dict, src: int, dst: int, rnd: str, t: int) -> int:
    """t minus the newest stamp of src->dst (round rnd) that had arrived by iteration t (-1: none)."""
    stamps = [it for it in range(t + 1) if delivered.get((rnd, src, dst, it), t + 1) <= t]
    return t - (max(stamps) if stamps else -1)


def test_recording_is_complete_and_staleness_matches_the_proxy(tmp_path):
    run = "delays"
    args = ["--agents", "4", "--iterations", "8", "--horizon", "20", "--period-ms", "700", "--delay-prob", "0.4", "--max-delay", "2", "--drop-prob", "0.1", "--seed", "5", "--log-decisions"]
    p, _, out = start_up(tmp_path, run, *args)
    rc = finish(p, 120)
    assert rc in (0, 1), p.text
    s, plan = _config(out)
    # --- everything below comes from the MCAP alone ---
    msgs = _read(out, run)
    finals = {e.src: e.payload for t, e in msgs if e.kind == "final"}
    outs = [(t, e) for t, e in msgs if "/out/" in t]
    assert len(finals) == 4
    assert len(outs) == sum(f["sent"] for f in finals.values())  # sent by agents == recorded
    # one decision per message, equal to the delay model's for the seed, at the configured rates
    dec = {(e.payload["round"], e.payload["src"], e.payload["dst"], e.payload["it"]): e.payload for t, e in msgs if e.kind == "decision"}
    assert len(dec) == len(outs)
    assert set(dec) == {(t.rsplit("/", 1)[-1], e.src, e.dst, e.it) for t, e in outs}
    model = DelayModel(plan.delay, record=False)
    for (rnd, src, dst, it), d in dec.items():
        ref = model.decide(rnd, src, dst, it)
        assert (d["delay"], d["dropped"]) == (ref.delay, ref.dropped)
    n = len(dec)
    delayed = sum(d["delay"] > 0 for d in dec.values())
    dropped = sum(d["dropped"] for d in dec.values())
    for k, prob in ((delayed, 0.4), (dropped, 0.1)):
        assert abs(k - prob * n) <= 4 * np.sqrt(n * prob * (1 - prob)) + 1, (k, prob, n)
    assert {d["delay"] for d in dec.values() if d["delay"]} == {1, 2}
    # what the proxy forwarded: exactly the undropped messages (minus any still held at the stop)
    ins = Counter((a.round, a.src, a.dst, a.it) for a in map(arrival, iter_recording(os.path.join(out, "run.mcap"))) if a is not None)
    undropped = {k for k, d in dec.items() if not d["dropped"]}
    assert set(ins) <= undropped and max(ins.values()) == 1
    assert {k for k in undropped if k[3] + dec[k]["delay"] < plan.iterations - 1} <= set(ins)
    # the staleness each agent measured is the one the proxy's delays imply
    metrics = [e.payload | {"me": e.src} for t, e in msgs if e.kind == "metrics"]
    assert len(metrics) == 4 * plan.iterations
    assert not any(m["late"] for m in metrics), "an agent overran its period: the machine is too loaded for this check"
    delivered = {k: k[3] + d["delay"] for k, d in dec.items() if not d["dropped"]}
    checked = 0
    for m in metrics:
        t, me = m["t"], m["me"]
        for src, d in zip(m["stale_lg_src"], m["stale_lg"]):
            assert d == _expected_staleness(delivered, src, me, "lg", t), ("lg", src, me, t)
            checked += 1
        for src, d in zip(m["stale_gl_src"], m["stale_gl"]):
            assert d == _expected_staleness(delivered, src, me, "gl", t), ("gl", src, me, t)
            checked += 1
    assert checked == 4 * plan.iterations * 3 * 2
    assert max(max(m["stale_lg"] + m["stale_gl"]) for m in metrics) >= 2  # delays and drops really showed
    # and with every deadline met, the delayed multi-process run is the engine's run
    ref = run_plan(plan)
    tr = np.load(os.path.join(out, "trajectories.npz"))
    np.testing.assert_allclose(tr["x"], ref.x, atol=1e-6, rtol=0)


def test_second_terminal_agent_joins(tmp_path):
    run = "join"
    p, ep, out = start_up(tmp_path, run, "--agents", "2", "--wait-for", "3", "--iterations", "3", "--horizon", "12", "--period-ms", "500")
    try:
        pids = parse_pids(p.wait_line("pids:", 60))
        assert set(k for k in pids if k.startswith("agent-")) == {"agent-0", "agent-1"}
        # the join line is the exact command, with the endpoint the router listens on
        join = p.wait_line("waiting for 1 more agent to join; on each: ", 30).split("on each: ", 1)[1]
        assert re.fullmatch(f"swarm agent --connect {ep} --run {run} --key [0-9a-f]{{64}}", join), join
        joiner = Proc(["-m", "swarm.cli", *join.split()[1:]])
        rc = finish(p, 90)
        assert joiner.wait(30) == rc, joiner.text  # a joined agent exits with the run's verdict
    finally:
        p.kill_tree()
    assert rc in (0, 1), p.text
    assert "joined run join as agent 2: trajopt, da, 3 robots, 3 iterations" in joiner.text, joiner.text
    assert "agents: 3/3 on the roster" in p.text, p.text  # (the k/N lines before it depend on who came first)
    assert f"(exit code {rc})" in joiner.lines[-1], joiner.text
    s, plan = _config(out)
    assert plan.scenario.n_agents == 3 and len(s["goal_errors"]) == 3
    finals = {e.src for t, e in _read(out, run) if e.kind == "final"}
    assert finals == {0, 1, 2}
    assert "agent-2" not in s["pids"]  # the third agent was not spawned by swarm up


def test_a_joiner_with_a_wrong_run_id_or_no_router_fails_in_one_line(tmp_path):
    run = "here"
    p, ep, _ = start_up(tmp_path, run, "--agents", "2", "--wait-for", "3", "--iterations", "3", "--horizon", "12", "--period-ms", "500")
    try:
        p.wait_line("pids:", 60)
        t0 = time.monotonic()
        wrong = Proc(["-m", "swarm.cli", "agent", "--connect", ep, "--run", "elsewhere"])
        assert wrong.wait(30) == 2, wrong.text
        assert time.monotonic() - t0 < 15 + 5  # FIND_RUN_S, and the interpreter's start
        assert "error: --run" in wrong.text and "runs seen there: here" in wrong.text and ".rs:" not in wrong.text, wrong.text
    finally:
        p.kill_tree()
    nobody = Proc(["-m", "swarm.cli", "agent", "--connect", f"tcp/127.0.0.1:{free_port()}", "--run", run])
    assert nobody.wait(30) == 3, nobody.text
    assert "no router answers at" in nobody.text and ".rs:" not in nobody.text, nobody.text


def _start_long_run(tmp_path, run):
    p, _, out = start_up(tmp_path, run, "--agents", "3", "--iterations", "200", "--horizon", "12", "--period-ms", "300")
    line = p.wait_line("pids:", 60)
    pids = parse_pids(line)
    p.wait_line("iteration 2/", 60)
    return p, out, pids


def _all_gone(pids, timeout: float) -> None:
    wait_for(lambda: not any(pid_alive(v) for v in pids.values()), timeout, f"processes {pids} to end")


def test_kill_9_of_an_agent_brings_the_tree_down(tmp_path):
    p, out, pids = _start_long_run(tmp_path, "kill9")
    try:
        victim = pids["agent-1"]
        os.kill(victim, signal.SIGKILL)
        t0 = time.monotonic()
        rc = p.wait(10)
        elapsed = time.monotonic() - t0
        _all_gone(pids, 1.0)
    finally:
        p.kill_tree(list(pids.values()))
    assert elapsed < 5.0, elapsed
    assert rc == 3, p.text
    assert f"agent-1 (pid {victim}) killed by SIGKILL" in p.text
    assert f"(each process's log: {out}/logs/)" in p.text and "\x1b[" not in p.text  # the failure line names the logs, no ANSI codes
    s = json.loads(open(os.path.join(out, "summary.json")).read())
    assert s["success"] is False and "agent-1" in s["failure"]
    assert s["failure_detail"]["process"] == "agent-1" and s["failure_detail"]["exit"] == "killed by SIGKILL", s["failure_detail"]
    counts = summary_counts(os.path.join(out, "run.mcap"))
    assert counts is not None, "the recorder did not finish the file"
    msgs = _read(out, "kill9")
    its = [e.it for t, e in msgs if e.kind == "metrics"]
    assert max(its) >= 1 and any(e.kind == "copy" for t, e in msgs)


def test_ctrl_c_ends_everything_and_finalises_the_recording(tmp_path):
    p, out, pids = _start_long_run(tmp_path, "ctrlc")
    try:
        os.kill(p.p.pid, signal.SIGINT)
        t0 = time.monotonic()
        rc = p.wait(10)
        _all_gone(pids, max(0.1, 5.0 - (time.monotonic() - t0)))
        elapsed = time.monotonic() - t0
    finally:
        p.kill_tree(list(pids.values()))
    assert elapsed < 5.0, elapsed
    assert rc == 130, p.text
    counts = summary_counts(os.path.join(out, "run.mcap"))
    assert counts is not None and sum(counts.values()) > 0
    assert any("/control" in k for k in counts)


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--agents", "1"], "--agents=1"),
        (["--scenario", "trajopt", "--period-ms", "5"], "--period-ms=5.0"),
        (["--period-ms", "0.5"], "--period-ms=0.5"),
        (["--scenario", "maze"], "--scenario='maze'"),
        (["--admm-iters", "0"], "--admm-iters=0"),
        (["--k-neighbours", "0"], "--k-neighbours=0"),
        (["--backend", "mujoco"], "--backend='mujoco'"),
        (["--scenario", "circle", "--iterations", "3"], "--iterations=3"),
        (["--render", "out.png"], "--render="),
        (["--cmd-timeout", "0"], "--cmd-timeout=0.0"),
        (["--delay-prob", "1.5"], "--delay-prob=1.5"),
        (["--method", "central"], "--method='central'"),
        (["--listen", "udp/1.2.3.4:9"], "--listen='udp/1.2.3.4:9'"),
        (["--wait-for", "3"], "--wait-for=3"),
        (["--delay-prob", "0.3", "--max-delay", "0"], "--max-delay=0"),
        (["--run", "a/b"], "run='a/b'"),
    ],
)
def test_up_rejects_bad_options(args, fragment, capsys):
    assert cli_main(["up", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and fragment in err and "allowed" in err


def test_agent_rejects_bad_options(capsys):
    assert cli_main(["agent", "--run", "r", "--connect", "tcp/host"]) == 2
    assert "--connect='tcp/host'" in capsys.readouterr().err
    assert cli_main(["agent", "--run", "r", "--id", "-1"]) == 2


def test_no_orphans_when_the_supervisor_is_killed(tmp_path):
    p, out, pids = _start_long_run(tmp_path, "orphans")
    try:
        os.kill(p.p.pid, signal.SIGKILL)
        p.wait(5)
        _all_gone(pids, 5.0)  # children notice they were re-parented and shut down
    finally:
        p.kill_tree(list(pids.values()))
    # the recorder still finished its file on the way out
    assert summary_counts(os.path.join(out, "run.mcap")) is not None


def test_a_relative_out_is_the_same_folder_for_every_process(tmp_path):
    """Run from a folder of the user's (not the repository) with the default relative output:
    run.mcap lands beside summary.json, where the recorder process was told to write it."""
    from tests.integration.util import Proc, free_port

    p = Proc(["-m", "swarm.cli", "up", "--agents", "2", "--backend", "kinematic", "--admm-iters", "1", "--time-limit", "0.15", "--period-ms", "80", "-q",
              "--listen", f"tcp/127.0.0.1:{free_port()}", "--run", "rel"], cwd=tmp_path)
    assert finish(p, 120) in (0, 1), p.text
    out = tmp_path / "recordings" / "rel"
    assert (out / "run.mcap").is_file() and (out / "summary.json").is_file(), sorted(x.name for x in out.iterdir())
    assert f"wrote {Path('recordings') / 'rel' / 'run.mcap'}" in p.text
