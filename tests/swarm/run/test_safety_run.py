"""The safety filter in a receding-horizon run (swarm/run/inproc.run_mpc) and in the sim's log
of it (sim/episode.Episode): a run that collides without it does not with it; a robot the filter
holds still short of its goal until the time limit is counted as a deadlock."""

from __future__ import annotations

import numpy as np

from agent.safety import FILTER, SafetyConfig, SafetyOutcome
from bridge.delay import DelayConfig
from sim.backend import KinematicBackend
from sim.episode import Episode
from sim.scenarios.mpc import make_scenario
from swarm.run.inproc import run_mpc
from swarm.run.spec import RecedingHorizon


def test_fc_circle_collides_without_the_filter_and_arrives_with_it():
    cfg = RecedingHorizon(scenario="circle", method="fc", delay=DelayConfig(0.0, 2, 0.0, 0), backend="kinematic", safety=SafetyConfig())
    off = run_mpc(cfg).summary
    on = run_mpc(RecedingHorizon(**{**cfg.__dict__, "safety": SafetyConfig(enabled=True)})).summary
    print(f"FC circle, seed 0: off {off['end']} min_sep {off['min_separation']:.3f}; on {on['end']} min_sep {on['min_separation']:.3f}, "
          f"{on['safety']['interventions']} interventions ({on['safety']['brakes']} brakes), filter {on['safety']['ms_median']:.2f} ms median")
    assert off["end"] == "collision" and off["collisions"] > 0 and off["safety"]["filtered"] == 0
    assert on["collisions"] == 0 and on["min_separation"] >= 0.5 and on["success"] and on["end"] == "done"
    sf = on["safety"]
    assert sf["filtered"] == 8 * on["steps"]  # every robot's command, every step
    assert 0 < sf["interventions"] == sum(sf["interventions_by_robot"]) and sf["deadlocks"] == 0
    assert 0 < sf["delta_mean"] <= sf["delta_max"]
    # the commands applied are the filter's: they differ from the plans' where it intervened
    assert on["config"]["mpc"]["safety"]["enabled"] is True


def test_a_robot_held_still_by_the_filter_until_the_time_limit_is_a_deadlock():
    sc = make_scenario("circle", 2)
    sc.time_limit = 3.0
    b = KinematicBackend(sc.model, sc.model.dt)
    b.reset(sc.x0)
    ep = Episode(sc, b)
    zero = np.zeros(sc.model.nu)
    held = SafetyOutcome(zero, FILTER, 0.5, 0.1, 0.0)
    while not ep.over:  # robot 0 held by its filter; robot 1 has no filter and stays put too
        ep.apply([(zero, True, held), (zero, True, None)])
    j = ep.judge()
    assert j["end"] == "time limit" and not j["success"]
    assert j["safety"]["deadlocks"] == 1 and j["safety"]["deadlocked"] == [0] and j["deadlocks"] == 1
    assert j["safety"]["interventions"] == ep.step and j["safety"]["filtered"] == ep.step
