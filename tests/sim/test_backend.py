"""The kinematic backend (sim/backend.py) integrates each model's true motion: checked against the
closed forms of constant-input motion (double integrator, jerk-driven drone, Dubins car straight
and on a circular arc), with inputs clipped to the model's box and the car's speed to its range."""

from __future__ import annotations

import numpy as np
import pytest

from agent.models import DoubleIntegrator2D, Drone3D, DubinsCar
from sim.backend import BACKENDS, KinematicBackend

DT = 0.075


def _backend(model, x0):
    b = KinematicBackend(model, model.dt)
    b.reset(np.array(x0, float))
    return b


def test_double_integrator_matches_constant_acceleration_closed_form():
    p0, v0, a = np.array([1.0, -2.0]), np.array([0.5, 0.3]), np.array([1.5, -0.7])
    b = _backend(DoubleIntegrator2D(DT, a_max=4.0), [np.r_[p0, v0], np.zeros(4)])
    k = 13
    for _ in range(k):
        b.step(np.array([a, np.zeros(2)]))
    T = k * DT
    x = b.states()
    assert x[0, :2] == pytest.approx(p0 + v0 * T + 0.5 * a * T**2, abs=1e-12)
    assert x[0, 2:] == pytest.approx(v0 + a * T, abs=1e-12)
    assert x[1] == pytest.approx(np.zeros(4), abs=0)  # at rest with no input: stays put
    assert b.time == pytest.approx(T, abs=1e-12)


def test_double_integrator_input_is_clipped_to_a_max():
    b = _backend(DoubleIntegrator2D(DT, a_max=4.0), [[0.0, 0.0, 0.0, 0.0]])
    b.step(np.array([[10.0, -25.0]]))
    x = b.states()[0]
    a = np.array([4.0, -4.0])  # the box, not the command
    assert x[:2] == pytest.approx(0.5 * a * DT**2, abs=1e-14)
    assert x[2:] == pytest.approx(a * DT, abs=1e-14)


def test_drone_matches_constant_jerk_and_force_closed_form():
    m = Drone3D(DT)
    p0, v0, a0 = np.array([0.0, 1.0, 1.5]), np.array([0.2, -0.1, 0.0]), np.array([0.5, 0.0, -0.3])
    j, f = np.array([3.0, -1.0, 2.0]), np.array([0.5, 0.0, -1.0])
    b = _backend(m, [np.r_[p0, v0, a0]])
    k = 8
    for _ in range(k):
        b.step(np.r_[j, f][None])
    T = k * DT
    # p' = v, v' = a + f, a' = j with j, f constant
    a = a0 + j * T
    v = v0 + (a0 + f) * T + j * T**2 / 2
    p = p0 + v0 * T + (a0 + f) * T**2 / 2 + j * T**3 / 6
    assert b.states()[0] == pytest.approx(np.r_[p, v, a], abs=1e-12)


def test_drone_inputs_clipped_to_jerk_and_force_limits():
    m = Drone3D(DT, j_max=20.0, f_max=2.0)
    b = _backend(m, [np.zeros(9)])
    b.step(np.array([[100.0, -100.0, 0.0, 9.0, -9.0, 0.0]]))
    j, f = np.array([20.0, -20.0, 0.0]), np.array([2.0, -2.0, 0.0])
    x = b.states()[0]
    assert x[6:9] == pytest.approx(j * DT, abs=1e-14)
    assert x[3:6] == pytest.approx(f * DT + j * DT**2 / 2, abs=1e-14)


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5])
def test_dubins_straight_at_constant_speed_advances_v_k_dt(heading):
    v, k = 1.2, 17
    b = _backend(DubinsCar(DT), [[0.5, -1.0, heading, v]])
    for _ in range(k):
        b.step(np.zeros((1, 2)))
    x = b.states()[0]
    s = v * k * DT
    assert x == pytest.approx([0.5 + s * np.cos(heading), -1.0 + s * np.sin(heading), heading, v], abs=1e-12)


def test_dubins_constant_turn_follows_the_circular_arc():
    v, om, th0, k = 1.0, 1.3, 0.4, 20
    b = _backend(DubinsCar(DT), [[0.0, 0.0, th0, v]])
    for _ in range(k):
        b.step(np.array([[0.0, om]]))
    T = k * DT
    th = th0 + om * T
    arc = [v / om * (np.sin(th) - np.sin(th0)), -v / om * (np.cos(th) - np.cos(th0)), th, v]
    assert b.states()[0] == pytest.approx(arc, abs=1e-8)  # RK4, 10 sub-steps: error O(h^4)


def test_dubins_constant_acceleration_below_v_max():
    v0, a, k = 0.2, 1.5, 6  # v reaches 0.875 < v_max = 1.5
    b = _backend(DubinsCar(DT), [[0.0, 0.0, 0.0, v0]])
    for _ in range(k):
        b.step(np.array([[a, 0.0]]))
    T = k * DT
    assert b.states()[0] == pytest.approx([v0 * T + a * T**2 / 2, 0.0, 0.0, v0 + a * T], abs=1e-12)


def test_dubins_speed_stays_within_v_min_v_max():
    m = DubinsCar(DT, a_max=2.0, v_min=0.0, v_max=1.5)
    b = _backend(m, [[0.0, 0.0, 0.0, 1.4], [0.0, 5.0, 0.0, 0.1]])
    for _ in range(30):  # 2.25 s of full throttle / full brake: either would leave the range
        b.step(np.array([[2.0, 0.0], [-2.0, 0.0]]))
        assert m.v_min <= b.states()[1, 3] and b.states()[0, 3] <= m.v_max
    assert b.states()[:, 3] == pytest.approx([1.5, 0.0], abs=0)


def test_dubins_inputs_clipped_to_the_box():
    m = DubinsCar(DT, a_max=2.0, omega_max=2.0)
    b = _backend(m, [[0.0, 0.0, 0.0, 0.5]])
    b.step(np.array([[0.0, 50.0]]))
    assert b.states()[0, 2] == pytest.approx(2.0 * DT, abs=1e-14)  # theta' = omega, clipped
    b2 = _backend(m, [[0.0, 0.0, 0.0, 0.5]])
    b2.step(np.array([[-40.0, 0.0]]))
    assert b2.states()[0, 3] == pytest.approx(0.5 - 2.0 * DT, abs=1e-14)


def test_reset_states_time_and_shutdown():
    b = _backend(DoubleIntegrator2D(DT), [[0.0, 0.0, 1.0, 0.0]])
    b.step(np.zeros((1, 2)))
    s = b.states()
    s[:] = 99.0  # a copy: the caller cannot move the robots
    assert b.states()[0, 0] == pytest.approx(DT)
    assert b.contacts() == set()  # no bodies, no contacts
    b.reset(np.array([[3.0, 4.0, 0.0, 0.0]]))
    assert b.time == 0.0
    assert b.states()[0] == pytest.approx([3.0, 4.0, 0.0, 0.0])
    b.shutdown()
    b.shutdown()  # idempotent
    assert set(BACKENDS) == {"pybullet", "kinematic"}
