"""Every numeric option is checked against the range a run can carry (swarm/core/limits.py) before
anything starts: an integer past int64, a negative count, nan or inf is one line on stderr naming
the option, exit 2, no output folder, and for `swarm up` no process tree (`run_up`, which opens the
router, is never reached). The largest accepted seed runs, and its setup message packs."""

from __future__ import annotations

import msgpack
import pytest

from swarm.cli import main
from swarm.core.limits import SEED_MAX

PAST_INT64 = str(2**63)  # one past what msgpack's int64 carries
HUGE = "99999999999999999999"  # the seed of the bug report: beyond uint64 too


class Started(Exception):
    """The run would have started (a process tree, a solve, a sweep)."""


@pytest.fixture
def nothing_runs(tmp_path, monkeypatch):
    """cwd a fresh folder, and every way a command starts work replaced by a refusal."""
    # the modules that bind these names at their import are imported first, so that none keeps a
    # patched one beyond this test
    import swarm.experiments.report  # noqa: F401
    import swarm.experiments.trials  # noqa: F401
    import swarm.experiments.zenoh_trials  # noqa: F401

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DISPLAY", raising=False)

    def refuse(*a, **k):
        raise Started("the checks let it through")

    # where each is defined, and where a command that imports it at its top binds it
    for where in ("swarm.deploy.run_up",  # swarm up: the router, the processes
                  "swarm.run.inproc.run_plan", "swarm.run.inproc.run_mpc",  # swarm plan
                  "agent.node.run_node",  # swarm agent: the connection
                  "swarm.experiments.spec.build_trials", "swarm.cli.experiment.build_trials"):  # swarm experiment
        monkeypatch.setattr(where, refuse)
    return tmp_path


def _refused(argv, option, capsys, here) -> str:
    before = set(here.iterdir())
    assert main(argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert err[0].startswith(f"error: {option}="), err[0]
    assert "Traceback" not in err[0]
    assert set(here.iterdir()) == before  # no recordings/, no output folder
    return err[0]


# every integer option of the commands that start runs, with what makes the command reach it
UP_INTS = [("--agents", []), ("--iterations", []), ("--horizon", []), ("--admm-iters", []), ("--k-neighbours", []), ("--max-delay", []),
           ("--seed", []), ("--seed", ["--scenario", "trajopt"]), ("--wait-for", []), ("--foxglove-port", [])]
PLAN_INTS = [("--agents", []), ("--neighbourhood", []), ("--iterations", []), ("--admm-iters", ["--scenario", "circle"]),
             ("--k-neighbours", ["--scenario", "circle"]), ("--sqp-steps", []), ("--max-delay", []), ("--seed", []), ("--seed", ["--scenario", "circle"])]
AGENT_INTS = [("--id", ["--run", "r1"])]
OTHER_INTS = [("--trials", ["experiment", "trajopt"]), ("--workers", ["experiment", "trajopt"]), ("--foxglove-port", ["replay", "x.mcap", "--summary"])]
CASES = ([("up", o, pre) for o, pre in UP_INTS] + [("plan", o, pre) for o, pre in PLAN_INTS] + [("agent", o, pre) for o, pre in AGENT_INTS]
         + [(pre[0], o, pre[1:]) for o, pre in OTHER_INTS])


@pytest.mark.parametrize("value", [PAST_INT64, HUGE, "-1"])
@pytest.mark.parametrize("command,option,pre", CASES, ids=[f"{c} {o} {' '.join(p)}".strip() for c, o, p in CASES])
def test_an_integer_past_its_range_is_refused_before_anything_starts(nothing_runs, capsys, command, option, pre, value):
    line = _refused([command, *pre, option, value], option, capsys, nothing_runs)
    assert line.startswith(f"error: {option}={value} is invalid: allowed "), line
    assert ("1..65535" if option == "--foxglove-port" else "an integer in ") in line, line


def test_the_seed_says_why_it_stops_at_int64(nothing_runs, capsys):
    line = _refused(["up", "--agents", "2", "--delay-prob", "0.5", "--max-delay", "3", "--drop-prob", "0.6", "--seed", HUGE], "--seed", capsys, nothing_runs)
    assert line == f"error: --seed={HUGE} is invalid: allowed an integer in 0..2**63-1 (it travels on the wire as a 64-bit integer)"


FLOATS = [
    ("up", "--delay-prob", []), ("up", "--drop-prob", []), ("up", "--time-limit", []), ("up", "--cmd-timeout", []), ("up", "--wait-timeout", []),
    ("up", "--wait-timeout", ["--scenario", "trajopt"]), ("plan", "--delay-prob", []), ("plan", "--drop-prob", []), ("plan", "--margin", []),
    ("plan", "--time-limit", ["--scenario", "circle"]), ("agent", "--setup-timeout", ["--run", "r1"]), ("replay", "--speed", ["x.mcap", "--summary"]),
    ("replay", "--from", ["x.mcap", "--summary"]), ("replay", "--to", ["x.mcap", "--summary"]),
    ("experiment", "--period-ms", ["trajopt", "--transport", "zenoh"]),
]


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
@pytest.mark.parametrize("command,option,pre", FLOATS, ids=[f"{c} {o} {' '.join(p)}".strip() for c, o, p in FLOATS])
def test_a_number_that_is_not_finite_is_refused(nothing_runs, capsys, command, option, pre, value):
    line = _refused([command, *pre, option, value], option, capsys, nothing_runs)
    assert "a number" in line, line


@pytest.mark.parametrize(
    "argv,option",
    [
        (["up", "--time-limit", "1e9"], "--time-limit"),  # 1.3e10 sim steps
        (["up", "--wait-timeout", "1e300"], "--wait-timeout"),  # beyond threading.TIMEOUT_MAX
        (["agent", "--run", "r1", "--id", "256"], "--id"),
        (["up", "--agents", "257"], "--agents"),
        (["up", "--delay-prob", "0.3", "--max-delay", "33"], "--max-delay"),  # the receivers drop it as stale
        (["up", "--scenario", "trajopt", "--horizon", "100", "--delay-prob", "0.3", "--max-delay", "40"], "--max-delay"),
        (["plan", "--sqp-steps", "0"], "--sqp-steps"),
    ],
)
def test_finite_values_beyond_what_a_run_carries_are_refused(nothing_runs, capsys, argv, option):
    _refused(argv, option, capsys, nothing_runs)


def test_the_largest_seed_reaches_the_run_and_its_setup_packs(nothing_runs, monkeypatch):
    seen = []

    def capture(cfg, stop=None):
        seen.append(cfg)
        raise Started

    monkeypatch.setattr("swarm.deploy.run_up", capture)
    for scenario in ("trajopt", "circle"):
        with pytest.raises(Started):
            main(["up", "--scenario", scenario, "--agents", "2", "--seed", str(SEED_MAX), "--quiet", "--out", str(nothing_runs / scenario)])
    for cfg in seen:
        assert cfg.spec.schedule.delay.seed == SEED_MAX
        assert msgpack.unpackb(msgpack.packb(cfg.spec.to_dict()))  # what the supervisor's setup carries
    with pytest.raises(OverflowError):  # and one more is what broke the run
        msgpack.packb(int(HUGE))


def test_swarm_plan_runs_with_the_largest_seed(tmp_path, capsys):
    out = tmp_path / "p"
    assert main(["plan", "--agents", "2", "--iterations", "2", "--sqp-steps", "1", "--delay-prob", "0.5", "--seed", str(SEED_MAX), "--out", str(out)]) in (0, 1)
    assert (out / "summary.json").exists()
    assert f"seed={SEED_MAX}" in capsys.readouterr().out
