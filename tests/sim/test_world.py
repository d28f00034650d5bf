"""The PyBullet world (sim/world.py, DIRECT mode): free bodies follow the robot's own model (the
kinematic backend's motion), touching robots are reported as contacts and pushed apart, contacts
with scenery are not robot pairs, and shutdown is idempotent."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from agent.models import Drone3D, DubinsCar  # noqa: E402
from sim.backend import KinematicBackend  # noqa: E402
from sim.scenarios.mpc import Box, MPCScenario  # noqa: E402
from sim.world import CAR_HALF, PyBulletWorld  # noqa: E402

DT = 0.075


def _scenario(model, x0, boxes=()) -> MPCScenario:
    x0 = np.array(x0, float)
    nx, nu = model.nx, model.nu
    q, r = np.ones(nx), np.ones(nu)
    return MPCScenario("t", model, x0, x0.copy(), 0.5, 0.2, 1.0, 0.2, q, r, q, boxes=list(boxes))


@pytest.fixture
def world():
    made = []

    def make(sc):
        w = PyBulletWorld(sc)
        made.append(w)
        return w

    yield make
    for w in made:
        w.shutdown()


@pytest.mark.parametrize(
    "model, x0, u",
    [
        (DubinsCar(DT), [[0, 0, 0.3, 0.5], [4, 4, -2.0, 1.0]], [[1.0, 0.8], [-0.5, -1.5]]),
        (
            Drone3D(DT),
            [[0, 0, 1.5, 0.2, 0, 0, 0, 0, 0], [4, 4, 2, 0, -0.3, 0.1, 0, 0, 0]],
            [[2, -1, 0.5, 0.3, 0, -0.2], [0, 1, -1, 0, 0.5, 0]],
        ),
    ],
    ids=["dubins", "drone"],
)
def test_free_bodies_follow_the_model_like_the_kinematic_backend(world, model, x0, u):
    sc = _scenario(model, x0)
    w = world(sc)
    k = KinematicBackend(model, DT)
    k.reset(sc.x0)
    u = np.array(u, float)
    for _ in range(12):
        w.step(u)
        k.step(u)
    assert w.time == pytest.approx(k.time)
    moved = np.abs(k.states() - sc.x0).max()
    assert moved > 0.3  # the comparison is about real motion
    assert w.states() == pytest.approx(k.states(), abs=1e-6)
    assert w.contacts() == set()


def test_touching_cars_are_a_contact_and_pushed_apart(world):
    gap = 0.3  # centres 0.3 m apart along their length: the 0.4 m long boxes overlap by 0.1 m
    assert gap < 2 * CAR_HALF[0]
    w = world(_scenario(DubinsCar(DT), [[0, 0, 0, 0], [gap, 0, 0, 0], [3, 3, 0, 0]]))
    w.step(np.zeros((3, 2)))
    assert w.contacts() == {(0, 1)}
    x = w.states()
    assert x[1, 0] - x[0, 0] > gap  # PyBullet is the truth for poses: the contact separated them
    assert x[2, :2] == pytest.approx([3.0, 3.0], abs=1e-9)


def test_touching_drones_are_a_contact(world):
    # centres 0.22 m apart, less than two radii (0.3 m)
    w = world(_scenario(Drone3D(DT), [[0, 0, 1.5, 0, 0, 0, 0, 0, 0], [0, 0.2, 1.6, 0, 0, 0, 0, 0, 0]]))
    w.step(np.zeros((2, 6)))
    assert w.contacts() == {(0, 1)}


def test_a_car_against_scenery_is_not_a_robot_contact(world):
    wall = Box((0.25, 0.0, 0.25), (0.1, 1.0, 0.25))  # overlaps car 0's front
    w = world(_scenario(DubinsCar(DT), [[0, 0, 0, 0], [3, 3, 0, 0]], boxes=[wall]))
    w.step(np.zeros((2, 2)))
    assert len(w.p.getContactPoints(physicsClientId=w.cid)) > 0  # it does touch the wall
    assert w.contacts() == set()


def test_reset_and_idempotent_shutdown(world):
    sc = _scenario(DubinsCar(DT), [[0, 0, 0, 1.0], [3, 3, 0, 0]])
    w = world(sc)
    w.step(np.zeros((2, 2)))
    assert w.states()[0, 0] == pytest.approx(DT, abs=1e-9)
    w.reset(sc.x0)
    assert w.time == 0.0 and w.states() == pytest.approx(sc.x0)
    w.shutdown()
    w.shutdown()
    assert w.cid is None
