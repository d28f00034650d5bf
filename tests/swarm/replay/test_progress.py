"""The progress bars: on stderr and only on a terminal, so what a command prints on stdout (parsed by
scripts and tests) is the same with and without them."""

from __future__ import annotations

import json

from swarm.cli import main as cli_main
from swarm.replay.progress import progress_bar
from tests.swarm.replay.test_inspect import _write


def test_no_bar_off_a_terminal(capsys, monkeypatch):
    monkeypatch.setenv("TTY_COMPATIBLE", "0")
    with progress_bar("reading") as bar:
        bar(5, 10)
    assert capsys.readouterr() == ("", "")


def test_a_bar_on_stderr_of_a_terminal_and_the_same_stdout(tmp_path, capsys, monkeypatch):
    killed = tmp_path / "killed.mcap"
    _write(killed, finish=False)
    assert cli_main(["inspect", str(killed), "--json"]) == 2  # read through (the bar follows the bytes), then refused
    plain = capsys.readouterr().out
    monkeypatch.setenv("TTY_COMPATIBLE", "1")
    monkeypatch.setenv("TERM", "xterm")
    assert cli_main(["inspect", str(killed), "--json"]) == 2
    out, err = capsys.readouterr()
    assert json.loads(out) == json.loads(plain)
    assert "reading" in err
    assert cli_main(["recover", str(killed), "-o", str(tmp_path / "fixed.mcap")]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("recovered ") and "recovering" in err
