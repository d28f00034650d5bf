"""The ranges a run can carry, and the one check of a number against its range: every numeric
option of the command line and every numeric field of a config file is checked here, at the edge,
with the name the user typed (`--seed`, `my.toml: trials`), before anything starts.

No import beyond the standard library and the errors: `swarm --help` loads this module."""

from __future__ import annotations

import math
import numbers

from swarm.core.errors import ConfigError

__all__ = [
    "DEFAULT_LISTEN",
    "DEFAULT_MPC_PERIOD_MS",
    "DEFAULT_PERIOD_MS",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_PLAN_FAILED",
    "EXIT_TREE_FAILED",
    "MAX_ADMM_ITERS",
    "MAX_AGENTS",
    "MAX_HORIZON",
    "MAX_ITERATIONS",
    "MAX_SIM_S",
    "MAX_SQP_STEPS",
    "MAX_TRIALS",
    "MAX_WAIT_S",
    "MAX_WORKERS",
    "PERIOD_MS",
    "PORT_MAX",
    "SEED_MAX",
    "SEED_WHY",
    "check_int",
    "check_number",
    "is_int",
    "is_number",
]

# the defaults the command line shows, here so that its --help loads none of the machinery:
# 8 agents on 2 cores: an iteration of all agents costs ~0.3-1 s of CPU early in the run (SQP
# steps over 8 copies), ~0.2 s later (docs/deploy.md)
DEFAULT_PERIOD_MS = 1000.0
DEFAULT_MPC_PERIOD_MS = 150.0  # MPC: the default period of the 8-car quick start (docs/sweeps/up_period.md)
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"  # the embedded router: loopback only
# exit codes of `swarm up`, `swarm plan` and a joined `swarm agent` (which exits with the run's)
EXIT_OK = 0  # run completed, plan successful
EXIT_PLAN_FAILED = 1  # run completed, but the plan collides or misses a goal
EXIT_TREE_FAILED = 3  # a process died, a wait timed out, the router could not listen
EXIT_INTERRUPTED = 130

# A seed travels in the setup message of every process of a deployed run, and a recording keeps
# it: msgpack's signed 64-bit integer is the widest every reader takes (beyond it `swarm up`
# failed in the supervisor's first message, with the whole process tree started).
SEED_MAX = 2**63 - 1
SEED_WHY = "(it travels on the wire as a 64-bit integer)"
PORT_MAX = 65535
# Robots in one run. `swarm up` spawns a process per local agent (59 MB resident once numpy,
# the QP solvers and zenoh are imported, measured), so 256 are 15 GB before their first solve;
# the proxy forwards N (N - 1) trajopt messages per round (65 280 at 256), and the in-process
# trajopt's collision pairs grow as N^2 too.
MAX_AGENTS = 256
# Worker processes of `swarm experiment`: each one a spawned interpreter with the solvers loaded,
# the same cost per process as an agent.
MAX_WORKERS = 256
# trajopt ADMM iterations. The supervisor keeps a record of each agent-iteration (~0.5 KB) for
# the summary (430 B, measured): 10 000 iterations of 8 agents are 35 MB, of 256 agents 1.1 GB.
# The paper runs 30.
MAX_ITERATIONS = 10_000
# ADMM iterations per MPC control step (the paper's 10): a step lasts that many periods, and a
# 20 s circle run of 267 steps at 100 is already 26 700 agent-iterations per agent.
MAX_ADMM_ITERS = 100
MAX_SQP_STEPS = 100  # re-linearisations per iteration (trajopt's default 5): each is a QP solve
# trajopt horizon K in knots (the shared 40): a copy message grows ~100 B per knot (4 KiB at 40),
# far below the wire's 1 MiB message cap at 1000, where one local QP already has ~6000 variables.
MAX_HORIZON = 1_000
MAX_TRIALS = 100_000  # seeds per condition of an experiment (the paper's grids use 10-20)
# Every timeout is a wait of the threading module (beyond threading.TIMEOUT_MAX, ~292 years,
# it raises OverflowError); a day is longer than any setup, roster or command is waited for.
MAX_WAIT_S = 86_400.0
# Sim seconds of an MPC run (the scenarios' 20-60 s): the episode holds every step's states,
# 48 000 steps of 75 ms at 3600 s.
MAX_SIM_S = 3_600.0
# The iteration period T of a deployed run, by problem family (ms): what `swarm up --period-ms`
# and `swarm experiment --transport zenoh --period-ms` accept.
PERIOD_MS = {"trajopt": (10.0, 600_000.0), "mpc": (1.0, 60_000.0)}


def is_int(v: object) -> bool:
    """An integer (numpy's too), and not a bool: `trials = true` is not one trial."""
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def is_number(v: object) -> bool:
    """A finite real number (an integer counts), not a bool, not nan or inf."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _int_text(v: int) -> str:
    return "2**63-1" if v == SEED_MAX else str(v)


def check_int(name: str, value: object, lo: int, hi: int | None = None, why: str = "") -> int:
    """`value` as an int in lo..hi (no upper end with hi None), else ConfigError naming `name`."""
    if not is_int(value) or value < lo or (hi is not None and value > hi):
        allowed = f"an integer >= {lo}" if hi is None else f"an integer in {_int_text(lo)}..{_int_text(hi)}"
        raise ConfigError(name, value, allowed + (f" {why}" if why else ""))
    return int(value)


def check_number(name: str, value: object, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, unit: str = "", why: str = "") -> float:
    """`value` as a finite float in [lo, hi] ((lo, hi] with lo_open), else ConfigError naming `name`."""
    ok = is_number(value) and (lo is None or (value > lo if lo_open else value >= lo)) and (hi is None or value <= hi)
    if not ok:
        u = f" {unit}" if unit else ""
        if lo is not None and hi is not None:
            allowed = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]{u}"
        elif lo is not None:
            allowed = f"a number {'>' if lo_open else '>='} {lo:g}{u}"
        elif hi is not None:
            allowed = f"a number <= {hi:g}{u}"
        else:
            allowed = "a finite number"
        raise ConfigError(name, value, allowed + (f" {why}" if why else ""))
    return float(value)
