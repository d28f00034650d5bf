"""Dynamics models against closed forms (matrix exponential) and finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from agent.models import DoubleIntegrator2D, Drone3D, DubinsCar, make_model
from swarm.errors import ConfigError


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
