"""`swarm experiment`: a config file's every field checked for its type and range, refused in one
line that names the file and the key; what the command prints while a sweep runs into a log (one
line per finished trial), when it is interrupted (how to resume) and with --report-only."""

from __future__ import annotations

import csv
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from swarm.cli import main

BASE = {"name": '"x"', "kind": '"trajopt"', "methods": '["da"]', "delay_prob": "[0.0]"}


def _toml(**fields: str) -> str:
    return "".join(f"{k} = {v}\n" for k, v in {**BASE, **fields}.items())


BAD = [
    # a str for an int, a float for an int, a bool for an int
    ("trials", '"two"'), ("trials", "2.0"), ("trials", "true"), ("seed0", "false"), ("agents", "3.5"), ("iterations", '"30"'),
    # a list with an element of the wrong type (or value)
    ("methods", '["da", 3]'), ("methods", '["fcc"]'), ("delay_prob", '[0.0, "a"]'), ("delay_prob", "[true]"), ("max_delay", "[1.5]"),
    ("global_update", "[1]"), ("solver", '["osqp", 2]'), ("safety", "[false]"),
    # a scalar where a list goes, a list where a scalar goes
    ("max_delay", "2"), ("delay_prob", "0.2"), ("methods", '"da"'), ("trials", "[2]"), ("name", '["x"]'), ("kind", "1"),
    # within its type, beyond what a run carries
    ("trials", "0"), ("seed0", "-1"), ("agents", "1000"), ("iterations", "100000"), ("max_delay", "[40]"), ("delay_prob", "[0.0, 0.0]"),
    ("name", '"../elsewhere"'),
]


@pytest.fixture
def nothing_runs(tmp_path, monkeypatch):
    # the modules that bind these names at their import are imported first, so that none keeps a
    # patched one beyond this test
    import swarm.experiments.report  # noqa: F401
    import swarm.experiments.trials  # noqa: F401
    import swarm.experiments.zenoh_trials  # noqa: F401

    monkeypatch.chdir(tmp_path)

    def refuse(*a, **k):
        raise AssertionError("the file was accepted: the sweep would have been built")

    monkeypatch.setattr("swarm.experiments.spec.build_trials", refuse)
    return tmp_path


@pytest.mark.parametrize("key,value", BAD, ids=[f"{k}={v}" for k, v in BAD])
def test_a_wrong_field_is_one_line_naming_the_file_and_the_key(nothing_runs, capsys, key, value):
    (nothing_runs / "my.toml").write_text(_toml(**{key: value}))
    before = set(nothing_runs.iterdir())
    assert main(["experiment", "--config", "my.toml"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert err[0].startswith(f"error: my.toml: {key}="), err[0]
    assert set(nothing_runs.iterdir()) == before


def test_the_message_shows_the_value_as_the_file_has_it(nothing_runs, capsys):
    (nothing_runs / "my.toml").write_text(_toml(trials='"two"', iterations="[3]"))
    assert main(["experiment", "--config", "my.toml"]) == 2
    assert capsys.readouterr().err.strip() == "error: my.toml: trials='two' is invalid: allowed an integer in 1..100000"


def test_integer_probabilities_are_the_same_conditions_as_their_floats(tmp_path):
    """`delay_prob = [0, 1]` is the [0.0, 1.0] of the trial keys (so a resumed sweep finds its rows)."""
    from swarm.experiments.spec import build_trials, load_spec

    (tmp_path / "a.toml").write_text(_toml(delay_prob="[0, 1]"))
    (tmp_path / "b.toml").write_text(_toml(delay_prob="[0.0, 1.0]"))
    keys = lambda p: [t.key for t in build_trials(load_spec(config=p))]
    assert keys(tmp_path / "a.toml") == keys(tmp_path / "b.toml")


def test_a_field_that_the_transport_cannot_run_names_the_file(tmp_path, capsys):
    (tmp_path / "z.toml").write_text(_toml(methods='["da", "central"]'))
    assert main(["experiment", "--config", str(tmp_path / "z.toml"), "--transport", "zenoh", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.startswith(f"error: {tmp_path / 'z.toml'}: methods='central'")
    (tmp_path / "z.toml").write_text(_toml(max_delay="[33]", delay_prob="[0.5]"))
    assert main(["experiment", "--config", str(tmp_path / "z.toml"), "--transport", "zenoh", "--out", str(tmp_path / "o")]) == 2
    assert "max_delay=[33] is invalid: allowed integers <= 32 with --transport zenoh" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# ---- output -------------------------------------------------------------------------------------
TINY = 'name = "tiny"\nkind = "trajopt"\nmethods = ["da", "fp"]\ndelay_prob = [0.5]\nmax_delay = [1, 2]\ntrials = 2\nagents = 3\niterations = 2\n'
LINE = re.compile(r"trial (\d+)/(\d+) done: trajopt (da|fp) P=0\.5 d_max=([12]) seed ([01]): (success|failure), \d+\.\d s \(ETA \d+:\d\d:\d\d\)")


def test_a_sweep_into_a_log_prints_a_line_per_finished_trial_and_report_only_only_the_report(tmp_path, capsys):
    cfg, out = tmp_path / "tiny.toml", tmp_path / "out"
    cfg.write_text(TINY)
    assert main(["experiment", "--config", str(cfg), "--out", str(out), "--workers", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    trials = [LINE.fullmatch(ln) for ln in lines if ln.startswith("trial ")]
    assert len(trials) == 8 and all(trials), lines
    assert [int(m[1]) for m in trials] == list(range(1, 9)) and {m[2] for m in trials} == {"8"}
    rows = {(r["method"], r["max_delay"], r["seed"]): r["success"] for r in csv.DictReader((out / "trials.csv").open())}
    for m in trials:  # each line says what its row in trials.csv says
        assert rows[(m[3], m[4], m[5])] == ("1" if m[6] == "success" else "0")
    assert lines[len(trials)].startswith("8/8 trials (8 run now in ")

    assert main(["experiment", "--config", str(cfg), "--out", str(out), "--report-only"]) == 0
    cap = capsys.readouterr()
    assert cap.out.splitlines() == [f"report:  {out / 'report.md'}, from 8/8 trials in {out / 'trials.csv'}"]
    assert "ETA" not in cap.out + cap.err and "run now" not in cap.out


def _start(cfg: Path, out: Path) -> subprocess.Popen:
    """The command in a session of its own, its stdout a pipe (not a terminal): Ctrl-C is a SIGINT to
    its process group, as a terminal sends it."""
    cmd = [sys.executable, "-m", "swarm.cli", "experiment", "--config", str(cfg), "--out", str(out), "--workers", "1"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})


def test_a_line_comes_as_each_trial_ends_and_ctrl_c_says_how_to_resume(tmp_path):
    cfg, out = tmp_path / "slow.toml", tmp_path / "out"
    cfg.write_text('name = "slow"\nkind = "trajopt"\nmethods = ["da"]\ndelay_prob = [0.5]\nmax_delay = [2]\ntrials = 12\nagents = 4\niterations = 8\n')
    proc = _start(cfg, out)
    try:
        first = proc.stdout.readline()  # flushed at the trial's end, not at the sweep's
        assert first.startswith("trial 1/12 done: trajopt da P=0.5 seed 0: "), first
        assert proc.poll() is None, "the line must come while the sweep still runs"
        os.killpg(proc.pid, signal.SIGINT)
        rest, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    kept = len(list(csv.DictReader((out / "trials.csv").open())))
    assert 1 <= kept < 12
    err_lines = [ln for ln in err.splitlines() if ln.strip()]
    assert err_lines == [f"interrupted: {kept}/12 trials are done, their rows kept in {out / 'trials.csv'}; the same command resumes with the other {12 - kept}"], err
    assert "Traceback" not in err
