"""The scenarios (sim/scenarios/mpc.py, sim/scenarios/trajopt.py): team sizes, starts and goals by
their geometry (antipodal on a circle, opposite belts, a tilted ring), separated starts, the registry's
names and errors; and the task logic driven with synthetic states: GoalReaching's done and makespan,
WarehouseTasks' deliveries, new goals on the other belt, deadlocks."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from agent.models import DoubleIntegrator2D, Drone3D, DubinsCar
from sim.scenarios.mpc import (
    DRONE_V_MAX,
    GoalReaching,
    MPCScenario,
    WarehouseTasks,
    circle,
    default_agents,
    drones,
    make_scenario,
    scenarios,
    warehouse,
)
from sim.scenarios.trajopt import CircleSwapConfig, circle_swap
from swarm.core.errors import ConfigError


def _min_pair_distance(p: np.ndarray) -> float:
    return min(float(np.linalg.norm(a - b)) for a, b in itertools.combinations(p, 2))


# --- the registry's names -------------------------------------------------------------------


def test_builtin_names_and_default_team_sizes():
    assert scenarios()[:3] == ("circle", "warehouse", "drones")
    assert (default_agents("circle"), default_agents("warehouse"), default_agents("drones")) == (8, 8, 10)
    assert make_scenario("drones").n == 10 and make_scenario("circle").n == 8
    assert make_scenario("warehouse", 6, seed=2).n == 6


@pytest.mark.parametrize("name", ["no_such_scenario", "double_integrator"])
def test_make_scenario_of_an_unknown_name_raises_config_error(name):
    with pytest.raises(ConfigError) as e:
        make_scenario(name)
    assert e.value.value == name


def test_steps_round_up_the_time_limit_without_float_noise():
    sc = circle(2)
    assert sc.steps == 267  # 20 s / 0.075 s = 266.7
    model = DoubleIntegrator2D(0.1)
    x0 = np.zeros((2, 4))
    mk = lambda T: MPCScenario("t", model, x0, x0, 0.5, 0.0, T, 0.2, np.ones(4), np.ones(2), np.ones(4))  # noqa: E731
    assert mk(3 * 0.1).steps == 3  # 0.30000000000000004 / 0.1 = 3.0000000000000004: still 3 steps
    assert mk(0.31).steps == 4


# --- circle ----------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 8, 30])
def test_circle_starts_and_goals_are_antipodal_on_the_circle(n):
    sc = circle(n, seed=3)
    R = max(3.5, 3.0 * n * 0.5 / (2 * np.pi))
    p = sc.x0[:, :2]
    assert sc.n == n and sc.x0.shape == (n, 4) and isinstance(sc.model, DubinsCar)
    assert np.linalg.norm(p, axis=1) == pytest.approx(np.full(n, R))
    assert sc.goals[:, :2] == pytest.approx(-p)
    # facing the centre, at rest, and the goal keeps the heading (a straight line through the centre)
    assert np.column_stack([np.cos(sc.x0[:, 2]), np.sin(sc.x0[:, 2])]) == pytest.approx(-p / R)
    assert sc.goals[:, 2] == pytest.approx(sc.x0[:, 2])
    assert np.all(sc.x0[:, 3] == 0)
    # evenly spaced up to the seeded jitter of at most 0.05 m of arc
    even = R * np.column_stack([np.cos(2 * np.pi * np.arange(n) / n), np.sin(2 * np.pi * np.arange(n) / n)])
    assert np.linalg.norm(p - even, axis=1).max() <= 0.05 + 1e-12
    assert _min_pair_distance(p) > sc.r_min


def test_circle_radius_override_and_seeds():
    assert np.linalg.norm(circle(4, radius=6.0).x0[:, :2], axis=1) == pytest.approx(np.full(4, 6.0))
    assert np.array_equal(circle(8, seed=1).x0, circle(8, seed=1).x0)
    assert not np.allclose(circle(8, seed=1).x0, circle(8, seed=2).x0)
    assert circle(8).task_logic().__class__ is GoalReaching


# --- warehouse -------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [4, 8, 12])
def test_warehouse_robots_start_on_one_belt_and_go_to_the_other(n):
    sc = warehouse(n, seed=1)
    g = sc.geometry
    bx, slots = g["belt_x"], np.array(g["slots_y"])
    assert sc.n == n and len(slots) == max(n, 4)
    side0 = np.arange(n) % 2
    assert sc.x0[:, 0].tolist() == [bx[s] for s in side0]
    assert sc.goals[:, 0].tolist() == [bx[1 - s] for s in side0]
    assert g["goal_side"] == (1 - side0).tolist()
    # facing the other belt, on slots, no two goals on one slot
    assert np.cos(sc.x0[:, 2]) == pytest.approx(np.where(side0 == 0, 1.0, -1.0))
    assert all(np.isclose(slots, y).any() for y in np.r_[sc.x0[:, 1], sc.goals[:, 1]])
    assert len({round(y, 6) for y in sc.goals[:, 1]}) == n
    assert _min_pair_distance(sc.x0[:, :2]) >= sc.r_min
    lo, hi = sc.x_bounds
    assert np.all(sc.x0 >= lo) and np.all(sc.x0 <= hi)
    assert np.all(sc.goals[:, :2] >= lo[:2]) and np.all(sc.goals[:, :2] <= hi[:2])
    assert isinstance(sc.task_logic(), WarehouseTasks)


def _at_goal(task, states, i):
    states[i, :2] = task.goals[i, :2]


def test_warehouse_a_robot_at_its_slot_gets_a_free_slot_on_the_other_belt():
    sc = warehouse(4, seed=0)
    bx, slots = sc.geometry["belt_x"], sc.geometry["slots_y"]
    for trial in range(5):
        task = WarehouseTasks(dataclasses.replace(sc, seed=trial))
        states = sc.x0.copy()
        side = task.side[0]
        others = {round(float(task.goals[j, 1]), 6) for j in range(1, 4) if task.side[j] == 1 - side}
        free = {round(y, 6) for y in slots} - others
        _at_goal(task, states, 0)
        task.update(states, 1.5)
        assert task.deliveries.tolist() == [1, 0, 0, 0]
        assert task.goals[0, 0] == bx[1 - side] and task.side[0] == 1 - side
        assert round(float(task.goals[0, 1]), 6) in free
        assert task.events == [{"t": 1.5, "robot": 0, "delivery": 1}]
        assert task.metrics()["deliveries"] == 1 and not task.done


def test_warehouse_goal_tol_is_inclusive():
    sc = warehouse(4, seed=0)
    task = sc.task_logic()
    states = sc.x0.copy()
    states[0, :2] = task.goals[0, :2] + [0.0, 0.25 - 1e-9]  # goal_tol 0.25
    states[1, :2] = task.goals[1, :2] + [0.0, 0.26]
    task.update(states, 0.1)
    assert task.deliveries.tolist() == [1, 0, 0, 0]


def test_warehouse_done_after_every_robot_delivers_its_target():
    sc = warehouse(4, seed=0)
    task = sc.task_logic()
    states = sc.x0.copy()
    for k, t in enumerate((2.0, 5.0)):
        assert not task.done
        for i in range(4):
            _at_goal(task, states, i)
        if k == 1:
            states[3, :2] = task.goals[3, :2] + [0.0, 1.0]  # robot 3 delivers only once: not done
        task.update(states, t)
    assert not task.done and task.deliveries.tolist() == [2, 2, 2, 1]
    _at_goal(task, states, 3)
    task.update(states, 7.0)
    assert task.done and task.makespan == 7.0
    m = task.metrics()
    assert m["deliveries"] == 8 and m["deliveries_per_robot"] == [2, 2, 2, 2] and m["deliveries_target"] == 2
    for i in range(4):
        _at_goal(task, states, i)
    task.update(states, 9.0)
    assert task.makespan == 7.0  # the first time, kept


def test_warehouse_robot_without_progress_for_deadlock_s_is_deadlocked():
    sc = warehouse(4, seed=0)
    task = sc.task_logic()  # deadlock_s = 10
    states = sc.x0.copy()
    d0 = task.goals[0, :2] - states[0, :2]
    d0 /= np.linalg.norm(d0)
    d1 = task.goals[1, :2] - states[1, :2]
    d1 /= np.linalg.norm(d1)
    for t in np.arange(0.0, 12.1, 2.0):  # t = 0, 2, ..., 12
        task.update(states, float(t))
        if t == 10.0:
            assert task.deadlocks == 0  # exactly deadlock_s without progress: not yet
        states[0, :2] += 0.2 * d0  # 0.2 m closer every 2 s: progress
        states[1, :2] += 0.01 * d1  # 0.06 m in 12 s: less than the 0.1 m that counts
    assert task.deadlocked.tolist() == [False, True, True, True] and task.deadlocks == 3
    task.update(states, 30.0)
    assert task.deadlocks == 3  # counted once per robot
    assert task.metrics()["deadlocks"] == 3 and task.deliveries.sum() == 0


# --- GoalReaching ----------------------------------------------------------------------------


def test_goal_reaching_done_when_all_within_goal_tol_and_makespan_kept():
    sc = circle(3)
    task = sc.task_logic()
    s = sc.goals.copy()
    s[0, :2] += [0.2 - 1e-9, 0.0]  # goal_tol 0.2: inside
    s[1, :2] += [0.0, 0.21]  # outside
    task.update(s, 1.0)
    assert not task.done and task.reached.tolist() == [True, False, True] and task.makespan is None
    assert task.metrics() == {"reached": 2}
    s[1, 2:] = [5.0, 1.0]  # heading and speed are not part of reaching
    s[1, :2] = sc.goals[1, :2] + [0.1, -0.1]
    task.update(s, 2.5)
    assert task.done and task.makespan == 2.5
    s[2, :2] += 5.0
    task.update(s, 4.0)
    assert task.done and task.makespan == 2.5 and task.metrics() == {"reached": 2}


# --- drones ----------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [4, 10, 24])
def test_drones_swap_across_a_tilted_ring(n):
    sc = drones(n, seed=2)
    R = max(3.0, 3.0 * n * 0.5 / (2 * np.pi))
    assert sc.n == n and sc.x0.shape == (n, 9) and isinstance(sc.model, Drone3D)
    assert sc.model.v_max == DRONE_V_MAX
    p, g = sc.x0[:, :3], sc.goals[:, :3]
    assert np.linalg.norm(p[:, :2], axis=1) == pytest.approx(np.full(n, R))
    assert g[:, :2] == pytest.approx(-p[:, :2])
    assert g[:, 2] == pytest.approx(3.0 - p[:, 2])  # mirrored about z = 1.5
    assert np.all((p[:, 2] >= 1.0 - 1e-12) & (p[:, 2] <= 2.0 + 1e-12))
    assert np.all(sc.x0[:, 3:] == 0) and np.all(sc.goals[:, 3:] == 0)
    lo, hi = sc.x_bounds
    assert np.all(sc.x0 >= lo) and np.all(sc.x0 <= hi) and np.all(sc.goals >= lo) and np.all(sc.goals <= hi)
    assert _min_pair_distance(p) > sc.r_min


# --- circle_swap (trajectory optimisation) ---------------------------------------------------


def test_circle_swap_geometry_and_neighbourhoods():
    cfg = CircleSwapConfig(n_agents=6, K=10)
    pr = circle_swap(cfg, seed=1)
    R = max(2.0, 3.0 * 6 * 0.5 / (2 * np.pi))
    p = pr.x0[:, :2]
    assert pr.n == 6 and cfg.circle_radius == R
    assert np.linalg.norm(p, axis=1) == pytest.approx(np.full(6, R))
    assert pr.goals[:, :2] == pytest.approx(-p) and np.all(pr.x0[:, 2:] == 0)
    assert pr.x_init.shape == (6, 11, 4) and pr.u_init.shape == (6, 10, 2)
    assert pr.x_init[:, 0] == pytest.approx(pr.x0) and pr.x_init[:, -1, :2] == pytest.approx(-p, abs=1e-12)
    assert all(nb[0] == i and sorted(nb) == list(range(6)) for i, nb in enumerate(pr.neighbours))
    assert _min_pair_distance(p) > pr.r_min
    near = circle_swap(CircleSwapConfig(n_agents=6, K=10, neighbourhood=3))
    assert all(len(nb) == 3 and nb[0] == i for i, nb in enumerate(near.neighbours))
    # P_l = {i : l in N_i}: the transpose of the neighbourhoods
    for l, P in enumerate(near.holders()):
        assert P[0] == l and set(P) == {i for i, nb in enumerate(near.neighbours) if l in nb}


@pytest.mark.parametrize(
    "kw", [{"n_agents": 1}, {"n_agents": 2.5}, {"K": 1}, {"neighbourhood": 0}, {"n_agents": 4, "neighbourhood": 5}]
)
def test_circle_swap_config_rejects_bad_values(kw):
    with pytest.raises(ConfigError):
        CircleSwapConfig(**kw)
