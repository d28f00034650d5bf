"""The circle swap with the shared configuration: DA at zero delay against the central reference."""

from __future__ import annotations

from dataclasses import replace

from bridge.delay import DelayConfig
from swarm.run.inproc import run_plan
from swarm.run.shared import SHARED
from swarm.run.spec import OneShot


def test_da_zero_delay_succeeds_and_cost_within_5_percent_of_central():
    da = run_plan(OneShot(scenario=SHARED.scenario, admm=SHARED.admm, delay=DelayConfig(0.0, 0, 0.0, 1))).summary
    central = run_plan(OneShot(scenario=SHARED.scenario, admm=replace(SHARED.admm, method="central"), delay=DelayConfig(0.0, 0, 0.0, 1))).summary
    assert central["success"] and da["success"]
    assert da["min_separation"] >= SHARED.scenario.r_min
    assert abs(da["cost"] - central["cost"]) <= 0.05 * central["cost"]
    assert da["messages"]["sent"] == 30 * 2 * 8 * 8
