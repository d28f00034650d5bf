"""One episode of the world (sim/episode.py), on two or three double integrators at dt = 0.1 whose
motion is worked out by hand: commands are clipped or replaced by the model's fallback (counted),
collisions by distance and by contact, the end at done / collision / time limit with its reason,
and judge()'s verdict, separation, makespan, cost and safety deadlocks."""

from __future__ import annotations

import numpy as np
import pytest

from agent.models import DoubleIntegrator2D
from agent.safety import FILTER, PASS, SafetyOutcome
from sim.backend import KinematicBackend
from sim.episode import Episode
from sim.scenarios.mpc import MPCScenario

DT = 0.1
Q, R, QF = np.ones(4), np.full(2, 0.1), np.full(4, 10.0)


def _scenario(x0, goals, r_min=0.5, time_limit=5.0, goal_tol=0.2) -> MPCScenario:
    model = DoubleIntegrator2D(DT, a_max=4.0)
    x0, goals = np.array(x0, float), np.array(goals, float)
    return MPCScenario("test", model, x0, goals, r_min, 0.0, time_limit, goal_tol, Q, R, QF)


def _episode(sc: MPCScenario) -> Episode:
    b = KinematicBackend(sc.model, sc.model.dt)
    b.reset(sc.x0)
    return Episode(sc, b)


def _zero(n: int) -> list:
    return [(np.zeros(2), True)] * n


class _Scripted:
    """A backend that holds still and reports the contacts it is told to (the PyBullet world's role)."""

    def __init__(self, x0, touching) -> None:
        self.x, self.touching, self.time = np.array(x0, float), set(touching), 0.0

    def step(self, u) -> None:
        self.time += DT

    def states(self):
        return self.x.copy()

    def contacts(self):
        return set(self.touching)

    def show_goals(self, goals) -> None:
        pass

    def shutdown(self) -> None:
        pass


def test_ok_commands_are_clipped_and_applied():
    sc = _scenario([[0, 0, 0, 0], [5, 5, 0, 0]], [[9, 9, 0, 0], [-9, -9, 0, 0]])
    ep = _episode(sc)
    u = ep.apply([(np.array([9.0, 1.0]), True), (np.array([0.0, -9.0]), True)])
    assert u.tolist() == [[4.0, 1.0], [0.0, -4.0]]
    # p += a dt^2 / 2, v += a dt
    assert ep.states[0] == pytest.approx([0.02, 0.005, 0.4, 0.1], abs=1e-12)
    assert ep.states[1] == pytest.approx([5.0, 4.98, 0.0, -0.4], abs=1e-12)
    assert ep.fallbacks == 0 and ep.missing == 0 and ep.step == 1


def test_missing_or_failed_command_gets_the_fallback_and_is_counted():
    sc = _scenario([[0, 0, 1.0, -0.5], [5, 5, 0.2, 0.0]], [[9, 9, 0, 0], [-9, -9, 0, 0]])
    ep = _episode(sc)
    u = ep.apply([None, (np.array([3.0, 3.0]), False)])
    # the double integrator's fallback brakes: clip(-v / dt, +-a_max)
    assert u.tolist() == [[-4.0, 4.0], [-2.0, 0.0]]
    assert ep.fallbacks == 2 and ep.missing == 1  # only the absent command is missing
    assert ep.fallbacks_by_robot.tolist() == [1, 1]
    ep.apply([(np.zeros(2), True), None])
    j = ep.judge()
    assert j["fallbacks"] == 3 and j["missing_commands"] == 2 and j["fallbacks_by_robot"] == [1, 2]


def test_head_on_robots_collide_when_closer_than_r_min():
    # 2 m apart, closing at 4 m/s: d_k = 2 - 0.4 k -> 1.6, 1.2, 0.8, 0.4 (< r_min = 0.5) at step 4
    sc = _scenario([[-1, 0, 2, 0], [1, 0, -2, 0]], [[5, 5, 0, 0], [-5, 5, 0, 0]], r_min=0.5)
    ep = _episode(sc)
    for k in range(3):
        ep.apply(_zero(2))
        assert not ep.over, k
    assert ep.min_sep == pytest.approx(0.8)
    ep.apply(_zero(2))
    assert ep.over and ep.reason == "collision"
    j = ep.judge()
    assert j["success"] is False and j["end"] == "collision"
    assert j["collisions"] == 1 and j["collision_pairs"] == [(0, 1)]
    assert j["min_separation"] == pytest.approx(0.4)
    assert j["steps"] == 4 and j["makespan_s"] is None


def test_min_separation_is_the_closest_pass_over_the_run():
    # passing 1 m apart at 4 m/s: x gap 2 - 0.4 k, level at step 5 (d = 1), sqrt(5) apart at the end
    sc = _scenario([[-1, 0, 2, 0], [1, 1, -2, 0]], [[5, 5, 0, 0], [-5, 5, 0, 0]], time_limit=1.0)
    ep = _episode(sc)
    while not ep.over:
        ep.apply(_zero(2))
    j = ep.judge()
    assert j["end"] == "time limit" and j["collisions"] == 0
    assert j["min_separation"] == pytest.approx(1.0)
    assert np.linalg.norm(ep.states[0, :2] - ep.states[1, :2]) == pytest.approx(np.sqrt(5.0))


def test_touching_bodies_are_a_collision_even_with_centres_apart():
    x0 = [[0, 0, 0, 0], [3, 0, 0, 0], [0, 3, 0, 0]]
    sc = _scenario(x0, [[9, 9, 0, 0]] * 3)
    ep = Episode(sc, _Scripted(x0, {(1, 2)}))
    ep.apply(_zero(3))
    assert ep.reason == "collision"
    j = ep.judge()
    assert j["collision_pairs"] == [(1, 2)] and j["contacts"] == 1
    assert j["min_separation"] == pytest.approx(3.0)


def test_done_when_every_robot_is_within_goal_tol():
    # robot 0 at 1 m/s towards x = 1 (goal_tol 0.25): error 1 - 0.1 k <= 0.25 first at k = 8, t = 0.8 s;
    # robot 1 rests at its goal 3 m above robot 0's
    sc = _scenario([[0, 0, 1, 0], [1, 3, 0, 0]], [[1, 0, 1, 0], [1, 3, 0, 0]], goal_tol=0.25)
    ep = _episode(sc)
    while not ep.over:
        ep.apply(_zero(2))
        assert ep.step <= 8
    assert ep.reason == "done" and ep.step == 8
    j = ep.judge()
    assert j["success"] is True and j["end"] == "done" and j["collisions"] == 0
    assert j["makespan_s"] == pytest.approx(0.8) and j["sim_time_s"] == pytest.approx(0.8)
    assert j["goal_errors"] == pytest.approx([0.2, 0.0])
    # separation is judged after each step: closest at the last one, robot 0 at x = 0.8
    assert j["min_separation"] == pytest.approx(np.hypot(0.2, 3.0))
    assert j["reached"] == 2 and ep.reached() == 2


def test_time_limit_ends_the_episode():
    sc = _scenario([[0, 0, 0, 0], [2, 0, 0, 0]], [[0, 3, 0, 0], [2, 3, 0, 0]], time_limit=0.5)
    assert sc.steps == 5
    ep = _episode(sc)
    n = 0
    while not ep.over:
        ep.apply(_zero(2))
        n += 1
    assert n == 5 and ep.reason == "time limit"
    j = ep.judge()
    assert j["success"] is False and j["end"] == "time limit" and j["makespan_s"] is None
    assert j["steps"] == 5 and j["sim_time_s"] == pytest.approx(0.5)
    assert j["goal_errors"] == pytest.approx([3.0, 3.0]) and j["reached"] == 0


def test_collision_outranks_done():
    # both start on their goals, 0.3 m apart: done and collided at the first step
    x0 = [[0, 0, 0, 0], [0.3, 0, 0, 0]]
    ep = _episode(_scenario(x0, x0, r_min=0.5))
    ep.apply(_zero(2))
    assert ep.task.done and ep.reason == "collision"
    j = ep.judge()
    assert j["success"] is False and j["end"] == "collision" and j["makespan_s"] == pytest.approx(DT)


def test_stopped_is_the_reason_only_when_nothing_else_ended_it():
    ep = _episode(_scenario([[0, 0, 0, 0], [2, 0, 0, 0]], [[0, 3, 0, 0], [2, 3, 0, 0]]))
    assert ep.reason == "" and not ep.over
    ep.stopped = True
    assert ep.reason == "stopped" and not ep.over


def test_cost_is_the_stage_cost_of_the_executed_trajectory():
    # robot 0 rests 1 m from its goal for 2 steps: 3 states with e = (1,0,0,0), no input;
    # robot 1 at its goal pushes a = (1, 0): p = 0.005, 0.02; v = 0.1, 0.2
    sc = _scenario([[1, 0, 0, 0], [0, 5, 0, 0]], [[0, 0, 0, 0], [0, 5, 0, 0]])
    ep = _episode(sc)
    for _ in range(2):
        ep.apply([(np.zeros(2), True), (np.array([1.0, 0.0]), True)])
    c0 = 0.5 * (1 + 1) + 0.5 * 10 * 1
    c1 = 0.5 * (0.005**2 + 0.1**2) + 0.5 * 0.1 * (1 + 1) + 0.5 * 10 * (0.02**2 + 0.2**2)
    assert ep.judge()["cost"] == pytest.approx(c0 + c1, rel=1e-12)


def test_trajectories_stack_states_inputs_and_goals():
    sc = _scenario([[0, 0, 0, 0], [2, 0, 0, 0]], [[0, 3, 0, 0], [2, 3, 0, 0]])
    ep = _episode(sc)
    x, u, g = ep.trajectories()
    assert x.shape == (2, 1, 4) and u.shape == (2, 0, 2) and g.shape == (0, 2, 4)
    assert ep.judge()["cost"] is None  # nothing executed yet
    ep.apply([(np.array([1.0, 0.0]), True), (np.array([0.0, 2.0]), True)])
    ep.apply(_zero(2))
    x, u, g = ep.trajectories()
    assert x.shape == (2, 3, 4) and u.shape == (2, 2, 2) and g.shape == (2, 2, 4)
    assert x[:, 0] == pytest.approx(sc.x0)
    assert u[:, 0].tolist() == [[1.0, 0.0], [0.0, 2.0]] and u[:, 1].tolist() == [[0.0, 0.0]] * 2
    assert g[1] == pytest.approx(sc.goals)


def _outcome(mode: str) -> SafetyOutcome:
    return SafetyOutcome(u=np.zeros(2), mode=mode, delta=0.1, ms=0.5, h_min=1.0)


def test_robots_the_filter_holds_short_of_their_goal_are_deadlocked():
    # 20 steps (2 s, the whole window), everyone at rest: robot 0 filtered on 10 steps (half the
    # window: stuck), robot 1 on 9 (not), robot 2 on all 20 but at its goal (not)
    x0 = [[0, 0, 0, 0], [3, 0, 0, 0], [6, 0, 0, 0]]
    goals = [[0, 3, 0, 0], [3, 3, 0, 0], [6, 0, 0, 0]]
    ep = _episode(_scenario(x0, goals, time_limit=2.0))
    for s in range(20):
        ep.apply([(np.zeros(2), True, _outcome(FILTER if s < 10 else PASS)),
                  (np.zeros(2), True, _outcome(FILTER if s < 9 else PASS)),
                  (np.zeros(2), True, _outcome(FILTER))])
    assert ep.reason == "time limit"
    j = ep.judge()
    assert j["safety"]["deadlocked"] == [0] and j["safety"]["deadlocks"] == 1
    assert j["deadlocks"] == 1 and j["success"] is False
    assert j["safety"]["filtered"] == 60 and j["safety"]["interventions_by_robot"] == [10, 9, 20]
