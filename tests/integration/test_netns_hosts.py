"""A swarm across hosts as three machines make it: three network namespaces joined by a bridge,
the head (`swarm up --hosts 2`) in one, a `swarm host` in each of the others, 4 agents each.
The result equals the in-process run, the recordings merge into one that reads as a one-host
recording, and the bytes that cross each host's link are fewer than when the same agents join
the head's one proxy (`swarm agent`): two agents of one host talk through their host's router.
Needs root and `ip netns` (skipped otherwise)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import numpy as np
import pytest

from agent.admm import ADMMConfig
from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from sim.scenarios.trajopt import CircleSwapConfig
from swarm.cli import main as cli_main
from swarm.recorder.log import read_log
from swarm.recorder.summary import summarize
from swarm.run.inproc import run_mpc, run_plan
from swarm.run.shared import SHARED
from swarm.run.spec import OneShot, RecedingHorizon
from tests.integration.util import Proc, finish

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None, reason="needs root and iproute2 for network namespaces")

PER_HOST, HOSTS = 4, 2


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture(scope="module")
def three_hosts():
    """Namespaces H (head), P and Q on one bridge: 10.232.x.1, .2, .3 /24; each with its veth."""
    tag = os.getpid() % 250 + 1
    names = [f"swH{tag}", f"swP{tag}", f"swQ{tag}"]
    br = f"brsw{tag}"
    devs = [f"vh{tag}{k}" for k in range(3)]
    try:
        _ip("link", "add", br, "type", "bridge")
        _ip("link", "set", br, "up")
        for k, (ns, dev) in enumerate(zip(names, devs)):
            _ip("netns", "add", ns)
            _ip("link", "add", dev, "type", "veth", "peer", "name", f"{dev}b")
            _ip("link", "set", dev, "netns", ns)
            _ip("link", "set", f"{dev}b", "master", br)
            _ip("link", "set", f"{dev}b", "up")
            _ip("-n", ns, "addr", "add", f"10.232.{tag}.{k + 1}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
    except subprocess.CalledProcessError as e:
        _teardown(names, br)
        pytest.skip(f"cannot create network namespaces here: {e.stderr.decode(errors='replace').strip()}")
    yield names, devs, f"10.232.{tag}.1"
    _teardown(names, br)


def _teardown(names, br) -> None:
    for ns in names:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)  # takes its veth (and the bridge port) with it
    subprocess.run(["ip", "link", "del", br], capture_output=True)


def _bytes(ns: str, dev: str) -> int:
    """Bytes received + sent on a namespace's link so far."""
    read = lambda what: int(subprocess.run(["ip", "netns", "exec", ns, "cat", f"/sys/class/net/{dev}/statistics/{what}_bytes"], capture_output=True, text=True, check=True).stdout)
    return read("rx") + read("tx")


def _across(tmp_path, hosts, run: str, *args: str) -> tuple[int, dict, list[int], list]:
    """`swarm up --hosts 2` in the head's namespace, `swarm host` (as printed) in the others: the
    head's exit code, its summary, the bytes each host's link carried, the host processes."""
    names, devs, ip = hosts
    before = [_bytes(ns, d) for ns, d in zip(names[1:], devs[1:])]
    up = Proc(["-m", "swarm.cli", "up", "--listen", f"tcp/{ip}:7447", "--run", run, "--out", str(tmp_path / run), "--agents", str(PER_HOST),
               "--hosts", str(HOSTS), "--host-agents", str(PER_HOST), "-q", *args], prefix=("ip", "netns", "exec", names[0]))
    hosts_p = []
    try:
        for h in range(HOSTS):
            line = up.wait_line(f"waiting for host h{h + 1} ", 60)
            cmd = line.split("on it: ", 1)[1].split()
            hosts_p.append(Proc(["-m", "swarm.cli", *cmd[1:], "--out", str(tmp_path / f"{run}-h{h + 1}")], prefix=("ip", "netns", "exec", names[h + 1])))
        rc = finish(up, 300)
        for hp in hosts_p:
            assert hp.wait(60) == rc, hp.text  # each host exits with the run's verdict
    finally:
        up.kill_tree()
        for hp in hosts_p:
            hp.kill_tree()
    after = [_bytes(ns, d) for ns, d in zip(names[1:], devs[1:])]
    s = json.loads((tmp_path / run / "summary.json").read_text())
    return rc, s, [a - b for a, b in zip(after, before)], hosts_p


def _joined(tmp_path, hosts, run: str, *args: str) -> list[int]:
    """The same agents with one proxy at the head: the others join it as `swarm agent`s."""
    names, devs, ip = hosts
    before = [_bytes(ns, d) for ns, d in zip(names[1:], devs[1:])]
    up = Proc(["-m", "swarm.cli", "up", "--listen", f"tcp/{ip}:7447", "--run", run, "--out", str(tmp_path / run), "--agents", str(PER_HOST),
               "--wait-for", str(PER_HOST * (HOSTS + 1)), "-q", *args], prefix=("ip", "netns", "exec", names[0]))
    joiners = []
    try:
        join = up.wait_line("waiting for ", 60).split("on each: ", 1)[1].split()
        for h in range(HOSTS):
            for k in range(PER_HOST):
                i = PER_HOST * (h + 1) + k
                joiners.append(Proc(["-m", "swarm.cli", *join[1:], "--id", str(i)], prefix=("ip", "netns", "exec", names[h + 1])))
        rc = finish(up, 300)
        for j in joiners:
            assert j.wait(60) == rc, j.text
    finally:
        up.kill_tree()
        for j in joiners:
            j.kill_tree()
    return [a - b for a, b in zip([_bytes(ns, d) for ns, d in zip(names[1:], devs[1:])], before)]


def _merged(tmp_path, run: str) -> dict:
    files = [str(tmp_path / run / "run.mcap")] + [str(tmp_path / f"{run}-h{h + 1}" / f"h{h + 1}.mcap") for h in range(HOSTS)]
    assert cli_main(["merge", *files, "-o", str(tmp_path / f"{run}.mcap")]) == 0
    return summarize(read_log(tmp_path / f"{run}.mcap"))


def test_trajopt_across_three_hosts_equals_in_process_and_keeps_host_traffic_home(tmp_path, three_hosts):
    n = PER_HOST * (HOSTS + 1)
    args = ("--iterations", "3", "--horizon", "12", "--period-ms", "1500")
    rc, s, crossed, _ = _across(tmp_path, three_hosts, "hosts", *args)
    assert rc in (0, 1), s  # 3 iterations: completed, maybe not a collision-free plan
    sc = CircleSwapConfig(**{**SHARED.scenario_kwargs(), "n_agents": n, "K": 12})
    ref = run_plan(OneShot(scenario=sc, admm=ADMMConfig(**{**SHARED.admm_kwargs(), "d_max": 0, "r_min": sc.r_min}), delay=DelayConfig(), iterations=3))
    assert abs(s["cost"] - ref.summary["cost"]) <= 1e-6 * max(1.0, abs(ref.summary["cost"])), (s["cost"], ref.summary["cost"])
    assert [h["agents"] for h in s["config"]["deploy"]["hosts"]] == ["4-7", "8-11"]
    m = _merged(tmp_path, "hosts")
    assert m["messages"]["seq"]["missing"] == 0 and m["messages"]["recorded"] == s["messages"]["sent"], m["messages"]
    assert m["cost"] == s["cost"]
    one = _joined(tmp_path, three_hosts, "joined", *args)
    print(f"bytes across each host's link: shards {crossed}, one proxy at the head {one}")
    assert all(a < 0.75 * b for a, b in zip(crossed, one)), (crossed, one)


def test_lock_step_mpc_across_three_hosts_equals_in_process(tmp_path, three_hosts):
    n = PER_HOST * (HOSTS + 1)
    t_limit, iters = 0.3, 2
    rc, s, _, _ = _across(tmp_path, three_hosts, "hostsmpc", "--scenario", "circle", "--backend", "kinematic", "--admm-iters", str(iters),
                          "--period-ms", "1500", "--fixed-period", "--time-limit", str(t_limit), "--seed", "1")
    assert rc in (0, 1), s
    assert s["timings"]["late_iterations"] == 0 and s["staleness"]["max"] == 0, (s["timings"], s["staleness"])  # else too loaded to compare
    ref = run_mpc(RecedingHorizon(scenario="circle", n_agents=n, method="da", delay=DelayConfig(0.0, 2, 0.0, 1), admm_iters=iters, backend="kinematic",
                                  time_limit=t_limit, safety=SafetyConfig(enabled=True)))
    tr = np.load(tmp_path / "hostsmpc" / "trajectories.npz")
    assert tr["x"].shape == ref.x.shape and np.abs(ref.u).max() > 0.1
    assert max(np.abs(tr["x"] - ref.x).max(), np.abs(tr["u"] - ref.u).max()) <= 1e-6
    m = _merged(tmp_path, "hostsmpc")
    assert m["messages"]["seq"]["missing"] == 0 and m["steps"] == s["steps"]


def test_a_host_killed_mid_run_is_an_agent_loss_for_each_of_its_agents(tmp_path, three_hosts):
    names, devs, ip = three_hosts
    run = "hostkill"
    up = Proc(["-m", "swarm.cli", "up", "--listen", f"tcp/{ip}:7447", "--run", run, "--out", str(tmp_path / run), "--agents", str(PER_HOST),
               "--hosts", str(HOSTS), "--host-agents", str(PER_HOST), "--scenario", "circle", "--backend", "kinematic", "--admm-iters", "2",
               "--period-ms", "400", "--fixed-period", "--time-limit", "1.5", "--on-agent-loss", "continue"], prefix=("ip", "netns", "exec", names[0]))
    hosts_p = []
    try:
        for h in range(HOSTS):
            cmd = up.wait_line(f"waiting for host h{h + 1} ", 60).split("on it: ", 1)[1].split()
            hosts_p.append(Proc(["-m", "swarm.cli", *cmd[1:], "--out", str(tmp_path / f"{run}-h{h + 1}")], prefix=("ip", "netns", "exec", names[h + 1])))
        up.wait_line("started:", 120)
        import time

        time.sleep(3.0)  # a few control steps in
        hosts_p[1].kill_tree()  # host h2, its router and (on their own, their parent gone) its children
        rc = finish(up, 300)
        assert hosts_p[0].wait(60) == rc, hosts_p[0].text
    finally:
        up.kill_tree()
        for hp in hosts_p:
            hp.kill_tree()
    assert rc in (0, 1), up.text  # the run ends with its verdict
    s = json.loads((tmp_path / run / "summary.json").read_text())
    lost = sorted(e["robot"] for e in s["agent_loss"]["events"] if e["event"] == "lost")
    assert lost == list(range(8, 12)), s["agent_loss"]
    # the killed host's recorder finished its file when its parent went; the three merge and read
    files = [tmp_path / run / "run.mcap", tmp_path / f"{run}-h1" / "h1.mcap", tmp_path / f"{run}-h2" / "h2.mcap"]
    h2 = files[2]
    if h2.exists():
        from swarm.recorder.reader import is_finished

        if not is_finished(h2):
            assert cli_main(["recover", str(h2), "-o", str(tmp_path / "h2.mcap")]) == 0
            files[2] = tmp_path / "h2.mcap"
    else:
        files = files[:2]
    assert cli_main(["merge", *map(str, files), "-o", str(tmp_path / "m.mcap")]) == 0
    m = summarize(read_log(tmp_path / "m.mcap"))
    assert m["steps"] == s["steps"] and m["agent_loss"] == s["agent_loss"]
    # nothing else lost: every sender but the killed host's agents and shards has all its seqs
    per = m["messages"]["seq"]["per_source"]
    assert all(v["missing"] == 0 for w, v in per.items() if w not in {str(i) for i in range(8, 12)} and not w.endswith("-h2")), per
