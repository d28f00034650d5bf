"""--period-ms auto: the period from stub warm-up times, by the rule of swarm/deploy/period.py."""

from __future__ import annotations

import math

import pytest

from swarm.core.errors import ConfigError
from swarm.deploy.period import MARGIN, STEP_MS, choose_period


def test_the_slowest_agents_q90_sets_the_period_and_the_first_cold_iteration_is_left_out():
    warm = {
        "0": [900.0] + [20.0] * 8,  # a cold first iteration, then fast
        "1": [50.0] + [30.0] * 7 + [40.0],
    }
    c = choose_period(warm, 0.7, 10.0, 60_000.0)
    q90_1 = 30.0 + 0.3 * (40.0 - 30.0)  # the linear q90 of 7 x 30, 1 x 40: position 0.9 * 7 = 6.3
    assert c.slowest_agent == "1" and math.isclose(c.slowest_ms, q90_1)
    assert c.period_ms == math.ceil(MARGIN * q90_1 / 0.7 / STEP_MS) * STEP_MS  # 2.0 * 33.0 / 0.7 = 94.3 -> 95
    assert c.period_ms == 95.0 and c.samples == 18 and c.median_ms == 25.0  # over 8 x 20, 7 x 30, 1 x 40
    assert "period auto: 95 ms" in c.describe(0.7)


def test_the_period_is_clamped_to_the_schedules_range():
    assert choose_period({"0": [1.0, 0.1, 0.1]}, 0.7, 10.0, 60_000.0).period_ms == 10.0
    assert choose_period({"0": [1.0, 1e6, 1e6]}, 0.7, 10.0, 60_000.0).period_ms == 60_000.0


def test_no_warm_up_numbers_is_a_clear_error():
    with pytest.raises(ConfigError, match="--period-ms"):
        choose_period({"0": [], "1": []}, 0.7, 10.0, 60_000.0)
