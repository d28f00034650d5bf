"""A join as another machine makes it: `swarm up` in one network namespace, listening on its
address of a veth pair (not loopback), and `swarm agent` in a second namespace joining over it.
The run ends with its verdict on both sides. Needs root and `ip netns` (skipped otherwise)."""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest

from tests.integration.util import Proc, finish

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None, reason="needs root and iproute2 for network namespaces")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture
def two_hosts():
    """Namespaces A and B joined by a veth pair: A is 10.231.x.1/30, B 10.231.x.2/30."""
    tag = os.getpid() % 250 + 1
    a, b = f"swA{tag}", f"swB{tag}"
    va, vb = f"vswa{tag}", f"vswb{tag}"
    try:
        _ip("netns", "add", a)
        _ip("netns", "add", b)
        _ip("link", "add", va, "type", "veth", "peer", "name", vb)
        _ip("link", "set", va, "netns", a)
        _ip("link", "set", vb, "netns", b)
        for ns, dev, addr in ((a, va, f"10.231.{tag}.1/30"), (b, vb, f"10.231.{tag}.2/30")):
            _ip("-n", ns, "addr", "add", addr, "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
    except subprocess.CalledProcessError as e:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot create network namespaces here: {e.stderr.decode(errors='replace').strip()}")
    yield a, b, f"10.231.{tag}.1"
    for ns in (a, b):
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)  # takes its end of the veth pair with it


def test_an_agent_joins_from_another_namespace_over_a_veth_pair(tmp_path, two_hosts):
    a, b, host = two_hosts
    ep, run = f"tcp/{host}:7447", "netjoin"
    up = Proc(["-m", "swarm.cli", "up", "--listen", ep, "--run", run, "--out", str(tmp_path / run), "--agents", "2", "--wait-for", "3",
               "--iterations", "3", "--horizon", "12", "--period-ms", "500"], prefix=("ip", "netns", "exec", a))
    joiner = None
    try:
        join = up.wait_line("waiting for 1 more agent to join; on each: ", 60).split("on each: ", 1)[1]
        joiner = Proc(["-m", "swarm.cli", *join.split()[1:]], prefix=("ip", "netns", "exec", b))
        rc = finish(up, 120)
        assert joiner.wait(60) == rc, joiner.text  # the verdict reached the other host
    finally:
        up.kill_tree()
        if joiner is not None:
            joiner.kill_tree()
    assert rc in (0, 1), up.text  # 1: three iterations do not reach the goals; the run completed
    assert f"joined run {run} as agent 2" in joiner.text and f"(exit code {rc})" in joiner.lines[-1], joiner.text
    assert up.lines[-1].startswith(("SUCCESS", "FAILURE")), up.text  # the result line comes last
