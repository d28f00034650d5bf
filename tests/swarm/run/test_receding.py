"""Receding-horizon runs in one process: the circle reaches its goals, the fallback path,
task logic, the PyBullet world against the true model, references re-anchored."""

from __future__ import annotations

import numpy as np
import pytest

from agent import horizon
from agent.models import DubinsCar
from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from sim.backend import KinematicBackend
from sim.scenarios.mpc import WarehouseTasks, circle, make_scenario, warehouse
from swarm.core.errors import ConfigError
from swarm.run import build, inproc
from swarm.run.spec import RecedingHorizon


def _motion(model, x, u, dt):
    """The true motion over dt, as the kinematic sim steps it."""
    return model.motion(x, u, dt)


def _small_circle(n: int, x0_patch=None):
    def make(name, n_agents, seed):
        sc = circle(n, seed, radius=2.0)
        if x0_patch is not None:
            x0_patch(sc)
        return sc

    return make


def test_four_car_circle_reaches_goals_without_collision(monkeypatch):
    monkeypatch.setattr(build, "make_scenario", _small_circle(4))
    cfg = RecedingHorizon(scenario="circle", method="da", delay=DelayConfig(0.0, 2, 0.0, 0), backend="kinematic", time_limit=12.0, safety=SafetyConfig())
    r = inproc.run_mpc(cfg)
    s = r.summary
    assert s["success"] and s["collisions"] == 0 and s["fallbacks"] == 0
    # independent checks from the executed trajectories, not from the summary
    sc, x, u = r.scenario, r.x, r.u
    gaps = np.linalg.norm(x[:, None, :, :2] - x[None, :, :, :2], axis=-1)
    gaps[np.arange(4), np.arange(4)] = np.inf
    assert gaps.min() >= sc.r_min
    assert np.linalg.norm(x[:, -1, :2] - sc.goals[:, :2], axis=1).max() <= sc.goal_tol
    assert s["makespan_s"] == pytest.approx(u.shape[1] * sc.model.dt)
    # what the sim did is the true model under the applied inputs (within the limits)
    for t in range(u.shape[1]):
        assert np.allclose(x[:, t + 1], _motion(sc.model, x[:, t], np.clip(u[:, t], sc.model.u_min, sc.model.u_max), sc.model.dt), atol=1e-9)
    assert np.all(np.abs(u) <= sc.model.u_max + 1e-12)  # commands are clipped to the limits


def test_infeasible_local_problem_applies_the_fallback(monkeypatch):
    # robot 0 starts at 3 m/s, far above v_max = 1.5: its local QP (speed bounds from knot 1)
    # is infeasible until the fallback has braked it back into the reachable range
    def fast(sc):
        sc.x0[0, 3] = 3.0

    monkeypatch.setattr(build, "make_scenario", _small_circle(3, fast))
    cfg = RecedingHorizon(scenario="circle", method="da", delay=DelayConfig(0.0, 2, 0.0, 0), backend="kinematic", time_limit=1.2, safety=SafetyConfig())
    r = inproc.run_mpc(cfg)
    model = r.scenario.model
    assert r.summary["fallbacks"] >= 1
    assert r.summary["solver_failures"] >= r.summary["fallbacks"]
    np.testing.assert_allclose(r.u[0, 0], [-model.a_max, 0.0])  # maximum deceleration, zero turn rate
    x1 = _motion(model, r.x[:, 0], r.u[:, 0], model.dt)
    np.testing.assert_allclose(r.x[0, 1], x1[0], atol=1e-12)
    assert r.x[0, 1, 3] < 3.0
    # once braked into range, robot 0 plans again (its later inputs are not the fallback)
    assert np.any(np.abs(r.u[0, 1:] - [-model.a_max, 0.0]).max(axis=1) > 1e-6)


def test_warehouse_hands_out_the_opposite_belt_on_arrival_and_detects_deadlock():
    sc = warehouse(4, seed=1)
    task = WarehouseTasks(sc, deliveries_target=2, deadlock_s=1.0)
    states = sc.x0.copy()
    i = 0
    side = task.side[i]
    states[i, :2] = task.goals[i, :2]  # robot 0 arrives
    task.update(states, 0.5)
    assert task.deliveries[i] == 1 and task.side[i] == 1 - side
    assert task.goals[i, 0] == pytest.approx(sc.geometry["belt_x"][1 - side])
    assert task.goals[i, 1] in sc.geometry["slots_y"]
    # the others, still, are deadlocked once deadlock_s passes without progress
    task.update(states, 1.0)
    task.update(states, 2.6)
    assert task.deadlocks == 3 and not task.deadlocked[i] or task.deadlocks == 4


def test_pybullet_world_follows_the_model_and_reports_contacts():
    from sim.world import PyBulletWorld

    sc = circle(2, 0, radius=2.0)
    world = PyBulletWorld(sc)
    kin = KinematicBackend(sc.model, sc.model.dt)
    kin.reset(sc.x0)
    u = np.array([[1.0, 0.0], [1.0, 0.0]])  # head-on, full acceleration
    touched = set()
    try:
        for _ in range(8):  # apart: PyBullet poses = the true model
            world.step(u)
            kin.step(u)
        assert np.abs(world.states() - kin.states()).max() < 1e-3
        for _ in range(80):
            world.step(u)
            touched |= world.contacts()
    finally:
        world.shutdown()
    assert touched == {(0, 1)}


def test_reanchored_reference_starts_at_the_state_and_obeys_the_model():
    car = DubinsCar(0.075)
    K = 20
    rng = np.random.default_rng(0)
    u_ref = rng.uniform(-3, 3, size=(K, 2))  # partly outside the limits
    x_ref = np.zeros((K + 1, 4))
    x_ref[:, 2] = 3.0
    x0 = np.array([0.1, -0.2, 3.0 - 2 * np.pi + 0.05, 1.4])  # heading wrapped by 2 pi
    X, U = car.reanchor(x0, x_ref, u_ref)
    assert X[0, 2] == pytest.approx(3.05)
    np.testing.assert_allclose(X[0, [0, 1, 3]], x0[[0, 1, 3]])
    assert np.all(U >= car.u_min - 1e-12) and np.all(U <= car.u_max + 1e-12)
    assert np.all(X[:, 3] >= car.v_min - 1e-12) and np.all(X[:, 3] <= car.v_max + 1e-12)
    for k in range(K):
        np.testing.assert_allclose(X[k + 1], car.step(X[k], U[k]), atol=1e-12)


def test_mpc_options_are_validated():
    with pytest.raises(ConfigError, match="backend"):
        RecedingHorizon(backend="unity", safety=SafetyConfig())
    with pytest.raises(ConfigError, match="admm_iters"):
        RecedingHorizon(admm_iters=0, safety=SafetyConfig())
    with pytest.raises(ConfigError, match="scenario"):
        make_scenario("maze")


@pytest.mark.parametrize("method", ["da", "fc"])
def test_rebase_reads_guesses_only_of_neighbours_not_carried(method):
    # rebase_agent computes guesses only where the agent does not carry data over (NaN elsewhere):
    # the agent must end up exactly as when every guess is given
    sc = make_scenario("circle", 6, 0)
    admm = RecedingHorizon(method=method, backend="kinematic", safety=SafetyConfig()).admm(sc)
    states = sc.x0.copy()
    nbrs = horizon.neighbourhoods(states, sc.model.pos_idx, 3)
    hold = horizon.holders_of(nbrs)
    a = horizon.build_agent(0, sc, admm, states, nbrs, hold, sc.goals[0])
    b = horizon.build_agent(0, sc, admm, states, nbrs, hold, sc.goals[0])
    rng = np.random.default_rng(1)
    others = [j for j in range(1, 6) if j not in nbrs[0]]
    steps = [
        (nbrs[0], frozenset()),
        ([0, nbrs[0][1], nbrs[0][2], others[0]], frozenset()),  # a new neighbour
        ([0, nbrs[0][1], nbrs[0][2], others[0]], frozenset({nbrs[0][2]})),  # one pinned
        ([0, nbrs[0][1], nbrs[0][2], others[0]], frozenset()),  # back from pinned
    ]
    assert any(not k for k in a.carried(*steps[1])) and any(k for k in a.carried(*steps[1]))
    for t, (nb, pinned) in enumerate(steps):
        states = states + rng.normal(scale=0.01, size=states.shape)
        hb = [[i] for i in range(6)]
        for j in nb[1:]:
            hb[j].append(0)
        horizon.rebase_agent(a, sc, 10 * t, states, nb, hb[0], sc.goals[0], pinned)
        gx, gu = horizon._guesses(sc, states, nb, pinned)  # every guess, the reference
        assert np.all(np.isfinite(gx))
        b.rebase(10 * t, nb, hb[0], states[nb], gx, gu, sc.cost(sc.goals[0]), pinned=pinned)
        names = ("X", "U", "Z", "W", "Y", "L", "z_stamp", "x0") if method == "da" else ("X", "U", "pred_stamp", "x0")
        for name in names:
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert np.all(np.isfinite(a.X)) and np.all(np.isfinite(a.U))
        a.local_update(10 * t)
        b.local_update(10 * t)


def test_warehouse_robots_leave_the_belt_for_their_next_task():
    # On arrival a robot stands at the belt, facing it, and is given a slot on the other belt.
    # Its shifted plan ends at rest, and about a standing car the linearised model has no
    # position sensitivity to heading: carried over, that plan kept every robot parked after
    # its first delivery (1 each before the fix). The new goal restarts the own plan from
    # the steering guess, and each robot makes its second delivery.
    # (With exact local solves, PIQP, the two robots meet head-on on the way back and circle
    # once before they pass: second deliveries by 16.4 s, against 11.9 s with OSQP's inexact
    # ones; a parked robot makes none at any time limit.)
    cfg = RecedingHorizon(scenario="warehouse", n_agents=2, method="da", delay=DelayConfig(0.0, 2, 0.0, 0), backend="kinematic", time_limit=20.0, safety=SafetyConfig())
    r = inproc.run_mpc(cfg)
    s = r.summary
    assert s["deliveries_per_robot"] == [2, 2] and s["deadlocks"] == 0 and s["collisions"] == 0
    assert s["success"] and s["makespan_s"] < 20.0
    # independently of the task logic's counters: each robot was at both belts, within tolerance
    sc, x, g = r.scenario, r.x, r.goals
    for i in range(2):
        hits = np.linalg.norm(x[i, 1 : len(g) + 1, :2] - g[:, i, :2], axis=1) <= sc.goal_tol
        assert hits.any()
        xs = x[i, :, 0]
        assert xs.min() < sc.geometry["belt_x"][0] + 0.3 and xs.max() > sc.geometry["belt_x"][1] - 0.3


def test_rebase_with_a_new_goal_restarts_the_own_plan_from_the_steering_guess():
    sc = make_scenario("warehouse", 4, 0)
    admm = RecedingHorizon(method="da", backend="kinematic", safety=SafetyConfig()).admm(sc)
    states = sc.x0.copy()
    nbrs = horizon.neighbourhoods(states, sc.model.pos_idx, 3)
    hold = horizon.holders_of(nbrs)
    a = horizon.build_agent(0, sc, admm, states, nbrs, hold, sc.goals[0])
    horizon.rebase_agent(a, sc, 0, states, nbrs[0], hold[0], sc.goals[0])
    a.local_update(0)
    kept = a.X[1:].copy()
    new_goal = sc.goals[0].copy()
    new_goal[0] = -new_goal[0]  # the other belt
    assert not a.carried(nbrs[0], frozenset(), True)[0] and a.carried(nbrs[0], frozenset(), False)[0]
    horizon.rebase_agent(a, sc, 10, states, nbrs[0], hold[0], new_goal)
    gx, gu = horizon.goal_guess(sc.model, states[0], new_goal, sc.K)
    assert np.array_equal(a.X[0], gx) and np.array_equal(a.U[0], gu) and np.array_equal(a.Z[0], gx)
    assert np.all(a.Y[0] == 0) and np.array_equal(a.z_own, gx)
    assert np.array_equal(a.cost.goal, new_goal)
    assert not np.array_equal(a.X[1:], kept)  # the neighbours' copies moved on (shifted), not re-guessed
    # the same goal again: nothing restarts
    horizon.rebase_agent(a, sc, 20, states, nbrs[0], hold[0], new_goal)
    assert not np.array_equal(a.X[0], gx)


def _fc_drones(**kw):
    return inproc.run_mpc(RecedingHorizon(scenario="drones", method="fc", delay=DelayConfig(0.0, 2, 0.0, 0), backend="kinematic", **kw))


@pytest.fixture(scope="module")
def fc_drones_soft():
    """FC, 10 drones, zero delay, seed 0, the MPC default (soft collision rows)."""
    return _fc_drones()


def test_ten_drone_swap_at_zero_delay_is_collision_free_within_the_speed_limit(fc_drones_soft):
    # The drones' speed limit (docs/sweeps/drone_speed.md): at 3 m/s per axis a drone's
    # crossing partner entered its 3 nearest only 2-3 steps before contact, and the zero-delay
    # swap collided for FC on every seed (this seed too). FC is the cheap method here.
    r = fc_drones_soft
    s, sc, x = r.summary, r.scenario, r.x
    assert s["success"] and s["collisions"] == 0
    # independent checks from the executed trajectories
    p = x[:, :, :3]
    gaps = np.linalg.norm(p[:, None] - p[None], axis=-1)
    gaps[np.arange(sc.n), np.arange(sc.n)] = np.inf
    assert gaps.min() >= sc.r_min
    assert np.linalg.norm(p[:, -1] - sc.goals[:, :3], axis=1).max() <= sc.goal_tol
    # the per-axis speed box, met to the solver's tolerance (OSQP eps 1e-3 on the scaled
    # problem: the executed peak is 1.01 m/s)
    assert np.abs(x[:, :, 3:6]).max() <= 1.02 * sc.model.v_max
    # each drone crosses the ring: 2 R apart in the plane, at most v_max sqrt(2) per second
    assert s["makespan_s"] >= 2 * sc.geometry["radius"] / (sc.model.v_max * np.sqrt(2)) - 1e-9


def test_fc_drones_with_hard_collision_rows_go_infeasible_where_soft_rows_stay_feasible(fc_drones_soft):
    # docs/sweeps/drones_hard.md: FC plans against its neighbours' previous predictions; with
    # hard rows those can leave its QP without a solution (the paper's FC-Opt failure mode),
    # answered by the fallback, which the drone announces as its prediction (agent/fc.py): its
    # neighbours plan around the braking drone, and this run still gets through. The soft rows
    # are what keeps the same run feasible throughout.
    hard, soft = _fc_drones(soft_collisions=None).summary, fc_drones_soft.summary
    assert hard["solver_failures"] > 0 and hard["fallbacks"] == hard["solver_failures"], hard
    assert hard["success"] and hard["collisions"] == 0, hard
    assert soft["solver_failures"] == 0 and soft["fallbacks"] == 0 and soft["success"], soft
