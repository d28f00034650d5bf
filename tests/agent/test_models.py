"""Dynamics models against closed forms (matrix exponential) and finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from agent.models import DoubleIntegrator2D, Drone3D, DubinsCar, make_model
from swarm.core.errors import ConfigError


def _zoh(Ac: np.ndarray, Bc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = Bc.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = Ac, Bc
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


def test_double_integrator_is_exact_zoh():
    m = DoubleIntegrator2D(0.075)
    Ac = np.zeros((4, 4))
    Ac[0, 2] = Ac[1, 3] = 1
    Bc = np.zeros((4, 2))
    Bc[2, 0] = Bc[3, 1] = 1
    A, B = _zoh(Ac, Bc, 0.075)
    np.testing.assert_allclose(m.A, A, atol=1e-14)
    np.testing.assert_allclose(m.B, B, atol=1e-14)


def test_drone_is_exact_zoh_of_its_continuous_model():
    m = Drone3D(0.075)
    I, Z = np.eye(3), np.zeros((3, 3))
    Ac = np.block([[Z, I, Z], [Z, Z, I], [Z, Z, Z]])
    Bc = np.block([[Z, Z], [Z, I], [I, Z]])
    A, B = _zoh(Ac, Bc, 0.075)
    assert (m.nx, m.nu) == (9, 6)
    np.testing.assert_allclose(m.A, A, atol=1e-14)
    np.testing.assert_allclose(m.B, B, atol=1e-14)


def test_dubins_linearisation_matches_finite_differences():
    m = DubinsCar(0.075)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 4))
    u = rng.normal(size=(5, 2))
    A, B, c = m.linearize(x, u)
    eps = 1e-6
    for k in range(5):
        for j in range(4):
            dx = np.zeros(4)
            dx[j] = eps
            fd = (m.step(x[k] + dx, u[k]) - m.step(x[k] - dx, u[k])) / (2 * eps)
            np.testing.assert_allclose(A[k][:, j], fd, atol=1e-8)
        for j in range(2):
            du = np.zeros(2)
            du[j] = eps
            fd = (m.step(x[k], u[k] + du) - m.step(x[k], u[k] - du)) / (2 * eps)
            np.testing.assert_allclose(B[k][:, j], fd, atol=1e-8)
        # exact at the reference point
        np.testing.assert_allclose(A[k] @ x[k] + B[k] @ u[k] + c[k], m.step(x[k], u[k]), atol=1e-12)
    amask, bmask = m.pattern()
    assert np.all(amask[np.abs(A).max(0) > 0]) and np.all(bmask[np.abs(B).max(0) > 0])


def test_limits_and_bad_input():
    assert np.all(DubinsCar().u_max == [2.0, 2.0])
    with pytest.raises(ConfigError, match="dt"):
        DoubleIntegrator2D(-1.0)
    with pytest.raises(ConfigError, match="model"):
        make_model("boat", 0.1)


def test_dubins_reanchor_is_exactly_the_clipped_step_rollout():
    # the reference formulation (numpy step + np.clip per knot); reanchor must equal it bit for bit
    car = DubinsCar(0.075)
    rng = np.random.default_rng(3)
    for trial in range(50):
        K = 12
        x0 = rng.normal(size=4) * [3, 3, 4, 1]
        x0[3] = (-0.0, 0.0, 1.5, 2.5, -1.0)[trial % 5]  # signed zero, bounds, outside them
        x_ref, u_ref = rng.normal(size=(K + 1, 4)) * 3, rng.normal(size=(K, 2)) * 3
        X, U = car.reanchor(x0, x_ref, u_ref)
        Xe, Ue = np.empty((K + 1, 4)), np.clip(u_ref, car.u_min, car.u_max)
        Xe[0] = x0
        Xe[0, 2] = x_ref[0, 2] + np.arctan2(np.sin(x0[2] - x_ref[0, 2]), np.cos(x0[2] - x_ref[0, 2]))
        for k in range(K):
            v = np.clip(Xe[k, 3], car.v_min, car.v_max)
            Ue[k, 0] = np.clip(Ue[k, 0], (car.v_min - v) / car.dt, (car.v_max - v) / car.dt)
            Xe[k + 1] = car.step(Xe[k], Ue[k])
            Xe[k + 1, 3] = np.clip(Xe[k + 1, 3], car.v_min, car.v_max)
        assert np.array_equal(X, Xe) and np.array_equal(U, Ue)
        assert np.array_equal(np.signbit(X), np.signbit(Xe))


@pytest.mark.parametrize("model", [DubinsCar(0.075), Drone3D(0.075), DoubleIntegrator2D(0.075)], ids=lambda m: m.name)
def test_linearize_of_a_batch_is_the_linearization_of_each_copy(model):
    rng = np.random.default_rng(4)
    K, m = 15, 4
    X, U = rng.normal(size=(m, K + 1, model.nx)) * 3, rng.normal(size=(m, K, model.nu))
    A, B, c = model.linearize(X, U)
    assert A.shape == (m, K, model.nx, model.nx) and B.shape == (m, K, model.nx, model.nu) and c.shape == (m, K, model.nx)
    for i in range(m):
        Ai, Bi, ci = model.linearize(X[i], U[i])
        assert np.array_equal(A[i], Ai) and np.array_equal(B[i], Bi) and np.array_equal(c[i], ci)


def test_dubins_steering_guess_turns_onto_the_goal_and_obeys_the_model():
    m = DubinsCar(0.075)
    x0 = np.array([3.5, 0.4, 0.0, 0.0])  # at rest, facing +x
    goal = np.array([-3.5, 1.2, 0.0, 0.0])  # behind it
    x, u = m.steer_guess(x0, goal, 40)
    assert x.shape == (41, 4) and u.shape == (40, 2)
    assert np.array_equal(x[0], x0)
    assert np.all(u >= m.u_min - 1e-12) and np.all(u <= m.u_max + 1e-12)
    assert np.all(x[:, 3] >= m.v_min - 1e-12) and np.all(x[:, 3] <= m.v_max + 1e-12)
    for k in range(40):  # a rollout of the model itself
        assert np.allclose(x[k + 1], m.step(x[k], u[k]), atol=1e-12)
    bearing = np.arctan2(goal[1] - x0[1], goal[0] - x0[0])
    assert abs(np.arctan2(np.sin(x[-1, 2] - bearing), np.cos(x[-1, 2] - bearing))) < 0.3
    assert np.linalg.norm(x[-1, :2] - goal[:2]) < np.linalg.norm(x0[:2] - goal[:2]) - 1.0
