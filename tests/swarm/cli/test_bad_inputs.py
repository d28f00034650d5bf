"""Every bad input a newcomer tried (the 38 cases of the first review, and the ones found along the
way): one line on stderr naming the option or the file, exit 2 (3 for `swarm agent` with no router:
the documented tree-failure code), no traceback, no path of the build machine, nothing started and
no output folder left."""

from __future__ import annotations

import socket

import pytest

from swarm.cli import main as cli_main

CASES = [
    ["up", "--agents", "-1"], ["up", "--agents", "0"], ["up", "--agents", "1"], ["up", "--delay-prob", "2"], ["up", "--delay-prob", "-0.1"],
    ["up", "--scenario", "nope"], ["up", "--method", "central"], ["up", "--method", "xyz"], ["up", "--period-ms", "0"], ["up", "--run", "bad id!"],
    ["up", "--listen", "garbage"], ["up", "--max-delay", "0", "--delay-prob", "0.4"], ["up", "--wait-for", "3", "--agents", "8"], ["up", "--solve-by", "2"],
    ["up", "--backend", "unity"], ["plan", "--agents", "-1"], ["plan", "--delay-prob", "2"], ["plan", "--method", "nope"], ["plan", "--agents", "abc"],
    ["replay", "missing.mcap", "--summary"], ["replay", "notes.mcap", "--summary"], ["replay", "notes.mcap", "--plot", "p"], ["replay", "missing.mcap"],
    ["inspect", "missing.mcap"], ["inspect", "notes.mcap"], ["recover", "missing.mcap"], ["recover", "notes.mcap"],
    ["agent", "--connect", "garbage", "--run", "nothing"], ["agent", "--run", "bad id!"], ["agent", "--run", "x", "--id", "-3"],
    ["agent", "--credentials", "missing.json", "--run", "nothing"], ["experiment", "nope"], ["experiment", "--config", "missing.toml"],
    ["experiment", "--config", "notes.mcap"], ["experiment"], ["bench", "--bogus"], ["nosuchcommand"],
    # found along the way, and the options added since
    ["up", "--safety", "maybe"], ["up", "--gui", "--agents", "2"], ["up", "--record", "some"], ["experiment", "mpc-circle", "--safety", "half"],
    ["experiment", "trajopt", "--executor", "spark"], ["experiment", "trajopt", "--scheduler", "tcp://h:1"],
]


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    (tmp_path / "notes.mcap").write_text("hello, not an mcap\n")
    return tmp_path


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and ".rs:" not in err and "cargo" not in err, err
    return lines[0]


@pytest.mark.parametrize("argv", CASES, ids=[" ".join(c) or "-" for c in CASES])
def test_bad_input_is_one_line_and_exit_2_with_nothing_started(here, argv, capsys):
    before = set(here.iterdir())
    assert cli_main(argv) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("error:") or "Usage" in line, line
    assert set(here.iterdir()) == before  # no recordings/, no output folder, no plot folder


def test_swarm_agent_with_no_router_is_one_line_and_the_tree_failure_code(here, capsys):
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert cli_main(["agent", "--connect", f"tcp/127.0.0.1:{port}", "--run", "nothing"]) == 3
    line = _one_line(capsys.readouterr().err)
    assert f"127.0.0.1:{port}" in line, line
