"""swarm/core/limits.py: the one range check of the command line and the config files, and the
configs that validate themselves with it (DelayConfig, the RunSpec schedules)."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from swarm.core.errors import ConfigError
from swarm.core.limits import MAX_AGENTS, SEED_MAX, check_int, check_number
from swarm.run.spec import RecedingHorizon, SimOptions


@pytest.mark.parametrize("bad", [True, False, 2.0, "2", None, [2], -1, 11])
def test_check_int_takes_only_integers_in_range(bad):
    with pytest.raises(ConfigError) as e:
        check_int("--n", bad, 0, 10)
    assert str(e.value) == f"--n={bad!r} is invalid: allowed an integer in 0..10"


def test_check_int_takes_numpy_integers_and_names_int64_by_its_bound():
    assert check_int("n", np.int64(3), 0, 10) == 3 and type(check_int("n", np.int64(3), 0)) is int
    assert check_int("seed", SEED_MAX, 0, SEED_MAX) == SEED_MAX
    with pytest.raises(ConfigError, match=r"seed=9223372036854775808 is invalid: allowed an integer in 0\.\.2\*\*63-1 \(why\)"):
        check_int("seed", SEED_MAX + 1, 0, SEED_MAX, "(why)")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, True, "0.5", None, -0.1, 1.5])
def test_check_number_takes_only_finite_numbers_in_range(bad):
    with pytest.raises(ConfigError, match=r"allowed a number in \[0, 1\]"):
        check_number("--p", bad, 0.0, 1.0)


def test_check_number_bounds():
    assert check_number("t", 1, 0.0, lo_open=True) == 1.0  # an int is a number
    with pytest.raises(ConfigError, match=r"t=0\.0 is invalid: allowed a number > 0 s"):
        check_number("t", 0.0, 0.0, lo_open=True, unit="s")
    with pytest.raises(ConfigError, match=r"allowed a finite number"):
        check_number("t", math.nan)


def test_the_seed_bound_is_what_the_wire_packs():
    assert msgpack.unpackb(msgpack.packb(SEED_MAX)) == SEED_MAX
    assert msgpack.unpackb(msgpack.packb(-SEED_MAX - 1)) == -SEED_MAX - 1  # int64, both ways


@pytest.mark.parametrize(
    "make,name",
    [
        (lambda: DelayConfig(seed=SEED_MAX + 1), "seed"),
        (lambda: DelayConfig(delay_prob=math.nan), "delay_prob"),
        (lambda: DelayConfig(drop_prob=math.inf), "drop_prob"),
        (lambda: DelayConfig(max_delay=True), "max_delay"),
        (lambda: RecedingHorizon(time_limit=math.inf, safety=SafetyConfig()), "time_limit"),
        (lambda: RecedingHorizon(n_agents=MAX_AGENTS + 1, safety=SafetyConfig()), "n_agents"),
        (lambda: RecedingHorizon(admm_iters=2.0, safety=SafetyConfig()), "admm_iters"),
        (lambda: RecedingHorizon(sqp_steps=0, safety=SafetyConfig()), "sqp_steps"),
        (lambda: RecedingHorizon(margin=math.nan, safety=SafetyConfig()), "margin"),
        (lambda: SimOptions(cmd_timeout_s=math.inf), "cmd_timeout"),
    ],
)
def test_configs_refuse_what_a_run_cannot_carry(make, name):
    with pytest.raises(ConfigError) as e:
        make()
    assert e.value.name == name


def test_configs_take_the_bounds_themselves():
    assert DelayConfig(0.5, 2, 0.0, SEED_MAX).seed == SEED_MAX
    assert RecedingHorizon(n_agents=MAX_AGENTS, time_limit=3600.0, safety=SafetyConfig()).n_agents == MAX_AGENTS
