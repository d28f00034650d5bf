"""The recording and live-view options of `swarm up` and `swarm replay`: a bad value is one line
naming it and what is allowed, exit code 2, before anything starts (no output folder, no process)."""

from __future__ import annotations

import socket

import pytest

from swarm.cli import main as cli_main


@pytest.fixture
def taken_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


@pytest.mark.parametrize(("args", "frag"), [
    (["--record", "raw"], "--record='raw' is invalid: allowed one of all, viz, none"),
    (["--foxglove", "--foxglove-port", "0"], "--foxglove-port=0 is invalid: allowed a TCP port in 1..65535"),
    (["--foxglove", "--foxglove-port", "65536"], "--foxglove-port=65536"),
    (["--foxglove", "--foxglove-host", "no.such.host.invalid"], "--foxglove-host='no.such.host.invalid'"),
    (["--foxglove", "--record", "none"], "--foxglove=True is invalid: allowed with --record all or viz"),
    (["--record", "viz", "--render", "x.gif"], "--render"),  # an MPC animation needs sim/state and cmd
])
def test_up_rejects_before_starting(tmp_path, capsys, args, frag):
    out = tmp_path / "run"
    assert cli_main(["up", "--out", str(out), "--listen", "tcp/127.0.0.1:1", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and frag in err, err
    assert not out.exists()


def test_up_and_replay_reject_a_port_in_use(tmp_path, capsys, taken_port):
    out = tmp_path / "run"
    assert cli_main(["up", "--out", str(out), "--foxglove", "--foxglove-port", str(taken_port)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"({taken_port} is in use)" in err and not out.exists()
    from tests.swarm.replay.test_inspect import _write

    f = tmp_path / "r.mcap"
    _write(f)
    for args in (["--foxglove", "--foxglove-port", str(taken_port)], ["--foxglove", "--speed", "0"]):
        assert cli_main(["replay", str(f), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    # a recording without /viz channels has nothing to serve
    from swarm.core.transport import free_loopback_port

    assert cli_main(["replay", str(f), "--foxglove", "--foxglove-port", str(free_loopback_port())]) == 2
    assert "has none" in capsys.readouterr().err
