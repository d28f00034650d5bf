"""A fault of the supervisor itself never hangs `swarm up`: an exception in its control thread or in
one of its Zenoh callbacks ends the whole tree with exit code 3 and a failure_detail that names it,
within seconds, and SIGTERM / SIGINT sent to such a supervisor are honoured. (A Zenoh session left
open at an exception once kept the interpreter in a futex wait for 11 minutes, deaf to signals.)

The fault is injected by a wrapper that patches the supervisor before running `swarm.cli.main`."""

from __future__ import annotations

import json
import signal
import time

import pytest

from tests.integration.util import Proc, finish, free_port, parse_pids, pid_alive, wait_for

# control() raises at the start (as an integer msgpack could not carry once did); or a callback
PATCHES = {
    "control": (
        "import swarm.deploy.supervisor as m\n"
        "orig = m.Supervisor.control\n"
        "def control(self, cmd, **payload):\n"
        "    if cmd == 'start':\n"
        "        raise OverflowError('Integer value out of range')\n"
        "    return orig(self, cmd, **payload)\n"
        "m.Supervisor.control = control\n"
    ),
    "callback": (
        "import swarm.deploy.events as m\n"
        "orig = m.Inlet._envelope\n"
        "def env(self, sample, shapes=None):\n"
        "    e = orig(self, sample, shapes)\n"
        "    if e.kind == 'metrics':\n"
        "        raise KeyError('a bug in a callback')\n"
        "    return e\n"
        "m.Inlet._envelope = env\n"
    ),
}


def _faulty_up(tmp_path, run: str, fault: str) -> tuple[Proc, str]:
    out = tmp_path / run
    argv = ["up", "--listen", f"tcp/127.0.0.1:{free_port()}", "--run", run, "--out", str(out), "--scenario", "trajopt", "--agents", "2",
            "--iterations", "40", "--horizon", "12", "--period-ms", "300", "-q"]
    code = PATCHES[fault] + f"import sys\nfrom swarm.cli import main\nsys.exit(main({argv!r}))\n"
    return Proc(["-c", code]), str(out)


@pytest.mark.parametrize("fault,shows", [("control", "OverflowError"), ("callback", "on_metrics")])
def test_a_fault_of_the_supervisor_ends_the_tree_with_exit_3_and_says_what(tmp_path, fault, shows):
    p, out = _faulty_up(tmp_path, f"fault-{fault}", fault)
    pids = parse_pids(p.wait_line("pids:", 60))
    t0 = time.monotonic()
    rc = finish(p, 60)
    took = time.monotonic() - t0
    assert rc == 3, p.text
    s = json.loads(open(f"{out}/summary.json").read())
    assert s["failure"] and shows in s["failure"] + json.dumps(s["failure_detail"]), (s["failure"], s["failure_detail"])
    assert s["failure_detail"]["process"] == "up", s["failure_detail"]
    wait_for(lambda: not any(pid_alive(v) for v in pids.values()), 10, "every child gone")
    print(f"{fault}: exit 3 {took:.1f} s after the tree was up: {s['failure']}")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_a_supervisor_whose_control_thread_raised_is_honoured(tmp_path, sig):
    p, out = _faulty_up(tmp_path, f"sig-{sig.name.lower()}", "control")
    pids = parse_pids(p.wait_line("pids:", 60))
    p.wait_line("Traceback", 60)  # the control thread has raised; the tree is being taken down
    t0 = time.monotonic()
    p.p.send_signal(sig)
    rc = finish(p, 30)
    took = time.monotonic() - t0
    # the failure (3), the interrupt (130), or the signal itself if it came as the process exited
    assert rc in (3, 130, -sig), p.text
    wait_for(lambda: not any(pid_alive(v) for v in pids.values()), 10, "every child gone")
    print(f"{sig.name}: exit {rc} {took:.1f} s after the signal")
