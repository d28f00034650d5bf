"""`swarm up` before anything starts (swarm/deploy/preflight.py): the router's port, a display for
--gui, a writable output folder, an open router without --secure; refusals are one line with exit 2,
no process tree and no output folder. And the join line and roster count of a run that waits for
joiners. No run is started here: `run_up` is replaced, the roster wait is driven by hand."""

from __future__ import annotations

import os
import socket
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest

from swarm.cli import main
from swarm.core.lifecycle import ShutdownFlag
from swarm.deploy import UpConfig, UpResult
from swarm.deploy.config import join_command, reachable
from swarm.deploy import startup
from swarm.deploy.events import NodeState
from swarm.deploy.preflight import PreflightError, port_problem, preflight, unwritable
from swarm.deploy.supervisor import Supervisor, TreeFailure
from swarm.run.spec import OneShot, RunSpec


@contextmanager
def _taken_port():
    """A port on 127.0.0.1 held by a listening socket (as another router would hold it)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        yield s.getsockname()[1]
    finally:
        s.close()


@pytest.fixture
def no_run(monkeypatch):
    """`run_up` must not be reached: nothing may start when the preflight refuses."""
    calls = []

    def refuse(cfg, stop=None):
        calls.append(cfg)
        raise AssertionError("run_up was called: the process tree would have started")

    monkeypatch.setattr("swarm.deploy.run_up", refuse)
    return calls


def _one_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    return err[0]


# ---- the preflight function ----------------------------------------------------------------------
def test_a_taken_default_port_moves_to_the_next_free_one(tmp_path):
    with _taken_port() as port:
        pf = preflight(None, tmp_path / "out", default=f"tcp/127.0.0.1:{port}")
        moved = int(pf.listen.rsplit(":", 1)[1])
        assert pf.listen.startswith("tcp/127.0.0.1:") and moved > port
        assert port_problem("127.0.0.1", moved) is None
        assert len(pf.notes) == 1 and f"port {port} on 127.0.0.1 is in use" in pf.notes[0] and pf.listen in pf.notes[0]
    assert not (tmp_path / "out").exists()


def test_a_taken_explicit_port_is_refused_with_a_free_one_suggested(tmp_path):
    with _taken_port() as port, pytest.raises(PreflightError) as e:
        preflight(f"tcp/127.0.0.1:{port}", tmp_path / "out")
    msg = str(e.value)
    assert msg.startswith(f"--listen tcp/127.0.0.1:{port}: ") and "in use" in msg and "e.g. --listen tcp/127.0.0.1:" in msg
    assert "\n" not in msg


def test_a_free_port_stays_and_says_nothing(tmp_path):
    with _taken_port() as port:
        pass  # released: free again (SO_REUSEADDR, as the router binds)
    pf = preflight(f"tcp/127.0.0.1:{port}", tmp_path)
    assert pf.listen == f"tcp/127.0.0.1:{port}" and pf.notes == ()


def test_an_address_of_another_machine_is_refused(tmp_path):
    with pytest.raises(PreflightError, match="192.0.2.1 is not an address of this machine"):
        preflight("tcp/192.0.2.1:7447", tmp_path)  # TEST-NET-1: never configured here


def test_gui_needs_a_display(tmp_path):
    with pytest.raises(PreflightError, match="--gui needs a display, but DISPLAY and WAYLAND_DISPLAY are not set"):
        preflight(None, tmp_path, gui=True, env={}, platform="linux")
    for env in ({"DISPLAY": ":0"}, {"WAYLAND_DISPLAY": "wayland-0"}):
        preflight(f"tcp/127.0.0.1:{_free()}", tmp_path, gui=True, env=env, platform="linux")
    preflight(f"tcp/127.0.0.1:{_free()}", tmp_path, gui=True, env={}, platform="darwin")  # no DISPLAY to ask for


def _free() -> int:
    with _taken_port() as port:
        return port


def test_an_output_folder_under_a_file_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    assert "notes.txt is a file, not a folder" in unwritable(tmp_path / "notes.txt" / "run")
    assert "is a file, not a folder" in unwritable(tmp_path / "notes.txt")
    with pytest.raises(PreflightError, match="^--out .*: the output folder cannot be created or written"):
        preflight(None, tmp_path / "notes.txt" / "run")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc takes no files on Linux only")
def test_an_output_folder_nobody_can_write_is_refused():
    assert "cannot write in /proc" in unwritable(Path("/proc/swarm-test/run"))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder all the same")
def test_a_read_only_folder_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert "cannot write in" in unwritable(ro / "run")
    finally:
        ro.chmod(0o700)


def test_the_writable_probe_leaves_nothing_behind(tmp_path):
    assert unwritable(tmp_path / "a" / "b") is None
    assert unwritable(tmp_path) is None
    assert list(tmp_path.iterdir()) == []


def test_an_open_router_without_secure_is_a_warning_not_an_error(tmp_path):
    port = _free()
    pf = preflight(f"tcp/0.0.0.0:{port}", tmp_path)
    assert pf.listen == f"tcp/0.0.0.0:{port}"
    assert len(pf.notes) == 1 and pf.notes[0].startswith("warning: --listen tcp/0.0.0.0:") and "--secure" in pf.notes[0]
    assert preflight(f"tcp/0.0.0.0:{port}", tmp_path, secure=True).notes == ()
    assert preflight(f"tcp/127.0.0.1:{port}", tmp_path).notes == ()


# ---- swarm up, stopped by its preflight ------------------------------------------------------------
def test_up_with_a_taken_explicit_port_exits_2_and_creates_nothing(tmp_path, capsys, no_run):
    out = tmp_path / "out"
    with _taken_port() as port:
        rc = main(["up", "--scenario", "trajopt", "--agents", "2", "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out)])
    assert rc == 2
    line = _one_line(capsys)
    assert line.startswith(f"error: --listen tcp/127.0.0.1:{port}: the router cannot listen there: port {port}") and "in use" in line
    assert not out.exists() and no_run == []


def test_up_gui_without_a_display_exits_2_and_creates_nothing(tmp_path, capsys, monkeypatch, no_run):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    out = tmp_path / "out"
    assert main(["up", "--agents", "2", "--backend", "kinematic", "--gui", "--out", str(out)]) == 2
    assert "error: --gui needs a display" in _one_line(capsys)
    assert not out.exists() and no_run == []


def test_up_gui_for_trajopt_is_refused(capsys, no_run):
    assert main(["up", "--scenario", "trajopt", "--gui"]) == 2
    assert "--gui=True is invalid: allowed only with an MPC scenario" in _one_line(capsys)


def test_up_into_an_unwritable_folder_exits_2(tmp_path, capsys, no_run):
    (tmp_path / "notes.txt").write_text("x")
    assert main(["up", "--scenario", "trajopt", "--agents", "2", "--out", str(tmp_path / "notes.txt" / "run")]) == 2
    line = _one_line(capsys)
    assert line.startswith("error: --out ") and "is a file, not a folder" in line
    assert no_run == []


def test_up_on_a_taken_default_port_runs_on_the_next_one(tmp_path, capsys, monkeypatch):
    seen = []

    def fake_run_up(cfg, stop=None):
        seen.append(cfg)
        return UpResult(3, "stopped by the test")

    monkeypatch.setattr("swarm.deploy.run_up", fake_run_up)
    with _taken_port() as port:
        monkeypatch.setattr("swarm.cli.up.DEFAULT_LISTEN", f"tcp/127.0.0.1:{port}")
        rc = main(["up", "--scenario", "trajopt", "--agents", "2", "--run", "moved", "--out", str(tmp_path / "out")])
    assert rc == 3 and len(seen) == 1
    listen = seen[0].listen
    assert listen != f"tcp/127.0.0.1:{port}" and int(listen.rsplit(":", 1)[1]) > port
    cap = capsys.readouterr()
    assert f"note: port {port} on 127.0.0.1 is in use" in cap.err and f"the router listens on {listen} instead" in cap.err
    assert f"swarm up: run moved, router on {listen}," in cap.out


def test_up_warns_about_an_open_router_and_goes_on(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("swarm.deploy.run_up", lambda cfg, stop=None: UpResult(3, "stopped by the test"))
    assert main(["up", "--scenario", "trajopt", "--agents", "2", "--listen", f"tcp/0.0.0.0:{_free()}", "--out", str(tmp_path / "out")]) == 3
    assert "warning: --listen tcp/0.0.0.0:" in capsys.readouterr().err


# ---- joining ----------------------------------------------------------------------------------------
def _cfg(tmp_path, listen="tcp/127.0.0.1:7450", agents=2, wait_for=4, wait_timeout_s=5.0) -> UpConfig:
    return UpConfig(spec=RunSpec(OneShot()), run="r1", out=tmp_path / "out", agents=agents, wait_for=wait_for, listen=listen, wait_timeout_s=wait_timeout_s)


def test_the_join_command_names_the_endpoint_and_the_run(tmp_path):
    assert join_command(_cfg(tmp_path)) == "swarm agent --connect tcp/127.0.0.1:7450 --run r1"
    wild = join_command(_cfg(tmp_path, listen="tcp/0.0.0.0:7450"))
    assert wild.startswith("swarm agent --connect tcp/") and "0.0.0.0" not in wild and wild.endswith(":7450 --run r1")
    assert reachable("tcp/10.1.2.3:7447") == "tcp/10.1.2.3:7447"


def test_the_join_command_of_a_secure_run_names_the_credentials(tmp_path):
    class Sec:
        listen, folder = "tls/127.0.0.1:7450", Path("/x/secure")

    assert join_command(_cfg(tmp_path, wait_for=3), Sec()) == "swarm agent --connect tls/127.0.0.1:7450 --run r1 --credentials /x/secure/agent-2.json"
    assert join_command(_cfg(tmp_path, wait_for=4), Sec()).endswith("--credentials /x/secure/agent-<id>.json, <id> one of 2..3")


def test_the_roster_wait_counts_joiners(tmp_path, capsys):
    sup = Supervisor(_cfg(tmp_path), ShutdownFlag(install=False))
    arrivals = iter(["0", "1", "2", "3"])

    def pump(timeout_s):  # one agent more on the roster per event-loop turn, and its first (sealed) status
        who = next(arrivals)
        sup.live.roster.add(who)
        sup.live.status[who] = NodeState.JOINED

    sup.watch.pump = pump
    startup.wait_roster(sup)
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("agents: ")]
    assert [ln.split(" on the roster")[0] for ln in lines] == ["agents: 2/4", "agents: 3/4", "agents: 4/4"], lines
    assert "waiting for 2 more" in lines[0] and "waiting for 1 more" in lines[1]
    assert not (tmp_path / "out").exists()


def test_a_liveliness_token_alone_is_no_agent(tmp_path):
    """Anyone who reaches the router can declare roster/<id>: an agent counts once it has spoken."""
    sup = Supervisor(_cfg(tmp_path), ShutdownFlag(install=False))
    sup.live.roster.update({"0", "1", "4242"})
    sup.live.status.update({"0": NodeState.JOINED, "1": NodeState.READY})
    assert sup.live.agents_present() == [0, 1]


def test_the_roster_wait_ends_at_its_deadline(tmp_path):
    sup = Supervisor(_cfg(tmp_path, wait_timeout_s=0.3), ShutdownFlag(install=False))
    sup.live.roster.update({"0", "1"})
    sup.live.status.update({"0": NodeState.JOINED, "1": NodeState.JOINED})
    sup.watch.pump = sup.stop.wait  # nobody joins: the event loop only waits its turn
    with pytest.raises(TreeFailure, match=r"waiting for 4 agents on the roster \(2/4 came\)"):
        startup.wait_roster(sup)
