"""The `swarm` command line's conventions: --version, shell completion, choices in --help, flags
without a metavar, help panels, and one-line errors (exit 2) for bad values."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from importlib.metadata import version

import pytest

from swarm.cli import main

ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _help(capsys, *args: str) -> str:
    assert main([*args, "--help"]) == 0
    return ANSI.sub("", capsys.readouterr().out)


def _one_error_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    return err[0]


def test_version_prints_the_installed_one(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"swarm {version('swarm')}"


def test_version_as_a_command_line():
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "--version"], capture_output=True, text=True, timeout=60, check=False)
    assert p.returncode == 0 and re.fullmatch(r"swarm \d+\.\d+\.\d+\S*", p.stdout.strip()), (p.stdout, p.stderr)


def test_completion_options_exist(capsys):
    text = _help(capsys)
    assert "--install-completion" in text and "--show-completion" in text and "--version" in text


@pytest.mark.parametrize(
    "words, offered",
    [
        ("swarm up --method ", {"da", "lb", "fp", "rb", "fc"}),
        ("swarm experiment tr", {"trajopt", "trajopt-updates"}),
    ],
)
def test_completion_offers_the_choices(words, offered):
    env = {**os.environ, "_SWARM_COMPLETE": "complete_bash", "COMP_WORDS": words, "COMP_CWORD": str(len(words.split(" ")) - 1)}
    p = subprocess.run([sys.executable, "-m", "swarm.cli"], capture_output=True, text=True, timeout=60, env=env, check=False)
    assert p.returncode == 0, p.stderr
    assert set(p.stdout.split()) == offered, p.stdout


@pytest.mark.parametrize(
    "command, choices",
    [
        ("up", ["circle|warehouse|drones|trajopt", "da|lb|fp|rb|fc", "osqp|piqp|hybrid", "pybullet|kinematic", "abort|continue"]),
        ("plan", ["da|lb|fp|rb|fc|central", "osqp|piqp|hybrid", "full|avg"]),
        ("experiment", ["inproc|zenoh", "osqp|piqp|hybrid"]),
    ],
)
def test_help_lists_the_choices(command, choices, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")  # one line per option: a choice list is never wrapped
    text = _help(capsys, command)
    for c in choices:
        assert c in text, (c, text)


@pytest.mark.parametrize(
    "command, panels",
    [
        ("up", ["Scenario", "Method", "Network", "Runtime", "Recording", "Security", "Output"]),
        ("plan", ["Scenario", "Method", "Network", "Output"]),
        ("experiment", ["Scenario", "Method", "Runtime", "Recording", "Output"]),
        ("agent", ["Network", "Runtime", "Security"]),
    ],
)
def test_help_groups_options_in_panels(command, panels, capsys):
    text = _help(capsys, command)
    for name in panels:
        assert re.search(rf"╭─ {name} ─", text), (name, text)


@pytest.mark.parametrize("command", ["up", "plan", "agent", "experiment", "replay", "bench"])
def test_flags_have_no_metavar(command, capsys):
    text = _help(capsys, command)
    assert "<bool>" not in text, text
    assert re.search(r"--help\s+Show this message", text), text


@pytest.mark.parametrize(
    "args, line",
    [
        (["up", "--scenario", "maze"], "--scenario='maze' is invalid: allowed one of circle, warehouse, drones, trajopt"),
        (["up", "--method", "central"], "--method='central' is invalid: allowed one of da, lb, fp, rb, fc"),
        (["up", "--backend", "mujoco"], "--backend='mujoco' is invalid: allowed one of pybullet, kinematic"),
        (["up", "--solver", "gurobi"], "--solver='gurobi' is invalid: allowed one of osqp, piqp, hybrid"),
        (["up", "--on-agent-loss", "maybe"], "--on-agent-loss='maybe' is invalid: allowed one of abort, continue"),
        (["plan", "--method", "zz"], "--method='zz' is invalid: allowed one of da, lb, fp, rb, fc, central"),
        (["plan", "--global-update", "mean"], "--global-update='mean' is invalid: allowed one of full, avg"),
        (["experiment", "trajopt", "--transport", "ros"], "--transport='ros' is invalid: allowed one of inproc, zenoh"),
        (["plan", "--agents", "abc"], "--agents='abc' is invalid: allowed an integer"),
        (["up", "--delay-prob", "half"], "--delay-prob='half' is invalid: allowed a number"),
    ],
)
def test_bad_value_is_one_line_naming_the_option_and_the_choices(args, line, capsys):
    assert main(args) == 2
    assert _one_error_line(capsys) == f"error: {line}"


def test_choices_ignore_case(capsys, monkeypatch, tmp_path):
    # accepted, then stopped at the next check: --agents 1 (a real run is not this test's business)
    assert main(["up", "--scenario", "TrajOpt", "--method", "DA", "--agents", "1", "--out", str(tmp_path / "o")]) == 2
    assert "--agents=1" in _one_error_line(capsys)


def test_bad_enum_value_as_a_command_line():
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "up", "--scenario", "nope"], capture_output=True, text=True, timeout=60, check=False)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip() == "error: --scenario='nope' is invalid: allowed one of circle, warehouse, drones, trajopt"


@pytest.mark.parametrize(
    "args, needle",
    [
        (["experiment"], "say which experiment: a name (drones, mpc-circle, mpc-circle-fc, mpc-sensitivity, trajopt, trajopt-updates, warehouse) or --config FILE"),
        (["replay", "missing.mcap"], "say what to do with the recording: --plot DIR"),
        (["up", "--run", "a b"], "--run='a b' is invalid"),
        (["agent", "--run", "a/b"], "--run='a/b' is invalid"),
    ],
)
def test_messages_name_options_not_internals(args, needle, capsys):
    assert main(args) == 2
    line = _one_error_line(capsys)
    assert needle in line, line
    assert "None" not in line and "action=" not in line and "experiment=" not in line and "key-expression" not in line, line


def test_the_listing_is_each_commands_own_docstring_and_imports_none_of_them():
    import importlib
    import subprocess
    import sys

    from swarm.cli import COMMANDS

    for name, (mod, fn, line) in COMMANDS.items():
        doc = " ".join((getattr(importlib.import_module(mod), fn).__doc__ or "").split())
        assert doc.startswith(line), (name, line, doc)
    code = ("import sys; from swarm.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.startswith(('swarm.cli.', 'numpy', 'zenoh', 'agent', 'sim'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
    assert eval(out) == ["swarm.cli.params"] or eval(out) == [], out  # no command module, no numpy, no zenoh
