"""ADMM agent: global and dual updates against hand computation, and against the central solve."""

from __future__ import annotations

import numpy as np
import pytest

from agent.admm import ADMMAgent, ADMMConfig
from agent.central import solve_central
from agent.local_qp import OsqpSettings, SolverConfig
from agent.messages import ConsensusMsg, CopyMsg
from bridge.delay import DelayConfig, DelayModel
from swarm.run.build import build_agents
from swarm.run.engine import Engine
from tests.conftest import ATOL, radial_problem

TIGHT = OsqpSettings(eps_abs=1e-8, eps_rel=1e-8, polish=True)


def _agent(problem, i: int, **kw) -> ADMMAgent:
    cfg = ADMMConfig(r_min=problem.r_min, **kw)
    nb = problem.neighbours[i]
    return ADMMAgent(i, problem.model, problem.K, problem.costs[i], nb, problem.holders()[i], problem.x0[nb], problem.x_init[nb], problem.u_init[nb], cfg)


def _copy(src, dst, it, x, u, y, lam, rho, mu):
    return CopyMsg(src, dst, it, x, u, y, lam, rho, mu)


@pytest.mark.parametrize("method", ["da", "fp", "lb", "rb"])
@pytest.mark.parametrize("rule", ["avg", "full"])
def test_global_update_matches_hand_computation(method, rule):
    p = radial_problem(n=3, K=4)
    a = _agent(p, 0, method=method, global_update=rule, d_max=2)
    rng = np.random.default_rng(0)
    K, nx, nu = p.K, 4, 2
    xs = [rng.normal(size=(K + 1, nx)) for _ in range(3)]
    us = [rng.normal(size=(K, nu)) for _ in range(3)]
    ys = [rng.normal(size=(K + 1, nx)) for _ in range(3)]
    ls = [rng.normal(size=(K, nu)) for _ in range(3)]
    sent_rho = [0.1, 0.05, 0.2]
    sent_mu = [0.001, 0.0005, 0.002]
    stamps = [5, 4, 3]  # at t=5: staleness 0, 1, 2
    for src, s in zip([0, 1, 2], stamps):
        a.receive(_copy(src, 0, s, xs[src], us[src], ys[src], ls[src], sent_rho[src], sent_mu[src]))
    out = a.global_update(5)
    d = np.array([0, 1, 2])
    if method == "da":
        rh, mh = 0.1 / (1 + d), 0.001 / (1 + d)
    elif method == "fp":
        rh, mh = np.full(3, 0.1), np.full(3, 0.001)
    elif method == "lb":
        rh, mh = np.full(3, 0.1 / 3), np.full(3, 0.001 / 3)
    else:
        rh, mh = np.array(sent_rho), np.array(sent_mu)
    if rule == "avg":
        wr = np.ones(3) if method in ("fp", "lb") else rh
        wm = np.ones(3) if method in ("fp", "lb") else mh
        z = sum(wr[i] * xs[i] for i in range(3)) / wr.sum()
        w = sum(wm[i] * us[i] for i in range(3)) / wm.sum()
    else:
        z = sum(ys[i] + rh[i] * xs[i] for i in range(3)) / rh.sum()
        w = sum(ls[i] + mh[i] * us[i] for i in range(3)) / mh.sum()
    assert {m.dst for m in out} == {0, 1, 2}
    for m in out:
        np.testing.assert_allclose(m.z, z, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(m.w, w, rtol=1e-12, atol=1e-12)


def test_full_and_avg_coincide_when_duals_sum_to_zero():
    p = radial_problem(n=3, K=4)
    rng = np.random.default_rng(1)
    xs = [rng.normal(size=(5, 4)) for _ in range(3)]
    us = [rng.normal(size=(4, 2)) for _ in range(3)]
    y = rng.normal(size=(3, 5, 4))
    y -= y.mean(0)
    lam = rng.normal(size=(3, 4, 2))
    lam -= lam.mean(0)
    zs = []
    for rule in ("avg", "full"):
        a = _agent(p, 0, method="fp", global_update=rule)
        for s in range(3):
            a.receive(_copy(s, 0, 0, xs[s], us[s], y[s], lam[s], 0.1, 0.001))
        zs.append(a.global_update(0)[0].z)
    np.testing.assert_allclose(zs[0], zs[1], atol=1e-12)


@pytest.mark.parametrize("method", ["da", "fp", "lb"])
def test_dual_update_matches_hand_computation(method):
    p = radial_problem(n=3, K=4)
    a = _agent(p, 0, method=method, d_max=2)
    rng = np.random.default_rng(2)
    a.X = rng.normal(size=a.X.shape)
    a.U = rng.normal(size=a.U.shape)
    y0, l0 = a.Y.copy(), a.L.copy()
    z = rng.normal(size=a.Z.shape)
    w = rng.normal(size=a.W.shape)
    stamps = [7, 6, 5]  # staleness 0, 1, 2 at t=7
    for c, j in enumerate(a.nbrs):
        a.receive(ConsensusMsg(j, 0, stamps[c], z[c], w[c]))
    a.dual_update(7)
    d = np.array([0, 1, 2])
    rho = {"da": 0.1 / (1 + d), "fp": np.full(3, 0.1), "lb": np.full(3, 0.1 / 3)}[method]
    mu = rho / 100.0
    np.testing.assert_allclose(a.Y, y0 + rho[:, None, None] * (a.X - z), atol=1e-12)
    np.testing.assert_allclose(a.L, l0 + mu[:, None, None] * (a.U - w), atol=1e-12)
    # the next local update uses the same penalties and z as this dual update
    np.testing.assert_allclose(a.rho, rho)
    np.testing.assert_allclose(a.Zs, z)
    assert a.stats.stale_gl == [1, 2]


def test_receive_keeps_newest_and_ignores_foreign():
    p = radial_problem(n=3, K=4)
    a = _agent(p, 0)
    z1 = np.ones((5, 4))
    a.receive(ConsensusMsg(1, 0, 3, z1, np.ones((4, 2))))
    a.receive(ConsensusMsg(1, 0, 2, 2 * z1, np.ones((4, 2))))  # older: ignored
    a.receive(ConsensusMsg(1, 2, 9, 3 * z1, np.ones((4, 2))))  # not for me
    a.receive(ConsensusMsg(7, 0, 9, 3 * z1, np.ones((4, 2))))  # not a neighbour
    assert a.z_stamp[1] == 3
    np.testing.assert_array_equal(a.Z[1], z1)


def test_distributed_equals_central_when_collisions_inactive():
    """Zero delay, constraints inactive: the ADMM fixed point is the central optimum."""
    p = radial_problem(n=4, K=20)
    cfg = ADMMConfig(method="da", r_min=p.r_min, solver=SolverConfig("osqp", TIGHT), sqp_steps=1)
    central = solve_central(p.model, p.K, p.costs, p.x0, p.x_init, p.u_init, cfg.rhs, solver=SolverConfig("osqp", TIGHT))
    assert central.ok
    agents = build_agents(p, cfg)
    Engine(agents, DelayModel(DelayConfig())).run(200)
    x = np.stack([a.plan()[0] for a in agents])
    u = np.stack([a.plan()[1] for a in agents])
    assert np.abs(x - central.x).max() < ATOL
    assert np.abs(u - central.u).max() < ATOL
    # and the run really moved: the solution is not the initial guess
    assert np.abs(x - p.x_init).max() > 0.1


def test_da_lb_fp_coincide_without_delay():
    p = radial_problem(n=3, K=10)
    plans = []
    for m in ("da", "lb", "fp"):
        agents = build_agents(p, ADMMConfig(method=m, r_min=p.r_min, d_max=0))
        Engine(agents, DelayModel(DelayConfig())).run(5)
        plans.append(np.stack([a.plan()[0] for a in agents]))
    np.testing.assert_array_equal(plans[0], plans[1])
    np.testing.assert_array_equal(plans[0], plans[2])
