"""The safety filter (agent/safety.py): stale plans on a head-on course do not collide with it and
do without it, a safe command passes untouched, the change is the least one (against an
independent nonlinear solve), no solution means braking, and the deployed message path carries
the same command as the in-process one."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from agent.models import DoubleIntegrator2D, Drone3D, DubinsCar
from agent.safety import BRAKE, FILTER, PASS, SafetyConfig, SafetyFilter, outcome_fields, outcome_of, safe_command
from sim.safety import separation
from swarm.core.errors import ConfigError
from swarm.core.wire import Shapes, decode, encode

R_MIN = 0.5
CFG = SafetyConfig(enabled=True)


def _motion(model, x, u, dt):
    """The true motion over dt, as the kinematic sim steps it."""
    return model.motion(x, u, dt)


def _head_on(name: str):
    """Two robots 6 m apart driving at each other at speed, and a nominal input that keeps pushing
    on: what each would do on a plan made from a stale copy that has the other still far away."""
    if name == "dubins":
        m = DubinsCar(0.075)
        x0 = [[-3, 0.02, 0.0, 1.5], [3, -0.02, np.pi, 1.5]]
        push = [np.array([2.0, 0.0]), np.array([2.0, 0.0])]
    elif name == "double_integrator":
        m = DoubleIntegrator2D(0.075, v_max=2.0)
        x0 = [[-3, 0.01, 1.5, 0], [3, -0.01, -1.5, 0]]
        push = [np.array([2.0, 0.0]), np.array([-2.0, 0.0])]
    else:
        m = Drone3D(0.075, v_max=1.0)
        x0 = [[-3, 0.01, 1.5, 1, 0, 0, 0, 0, 0], [3, -0.01, 1.5, -1, 0, 0, 0, 0, 0]]
        push = [np.array([0, 0, 0, 0.5, 0, 0.0]), np.array([0, 0, 0, -0.5, 0, 0.0])]
    return m, np.array(x0, float), push


def _fly(m, x, push, flt, steps=120):
    """Steps of the true dynamics (the model's own motion, as the sims integrate it); the smallest separation and the modes."""
    d_min, modes = np.inf, []
    for _ in range(steps):
        u = np.stack(push)
        if flt is not None:
            outs = [flt.filter(i, x, push[i]) for i in range(len(x))]
            u = np.stack([o.u for o in outs])
            modes += [o.mode for o in outs]
        x = _motion(m, x, np.clip(u, m.u_min, m.u_max), m.dt)
        d_min = min(d_min, separation(x, m.pos_idx, R_MIN)[0])
    return d_min, modes


@pytest.mark.parametrize("name", ["dubins", "double_integrator", "drone"])
def test_head_on_stale_plans_collide_without_and_keep_r_min_with_the_filter(name):
    m, x0, push = _head_on(name)
    off, _ = _fly(m, x0, push, None)
    on, modes = _fly(m, x0, push, SafetyFilter(m, R_MIN, CFG))
    print(f"{name}: min separation without the filter {off:.3f}, with it {on:.3f} (r_min {R_MIN}); modes {dict(zip(*np.unique(modes, return_counts=True)))}")
    assert off < R_MIN  # the scenario is a collision course
    assert on >= R_MIN
    assert FILTER in modes and modes[0] == PASS  # far apart the command passes; near it is changed


@pytest.mark.parametrize("name", ["dubins", "double_integrator", "drone"])
def test_a_safe_command_passes_unchanged(name):
    m, x0, _ = _head_on(name)
    flt = SafetyFilter(m, R_MIN, CFG)
    rng = np.random.default_rng(4)
    away = x0.copy()
    if name == "dubins":
        away[:, 2] += np.pi  # facing away from each other
    else:
        away[:, len(m.pos_idx): 2 * len(m.pos_idx)] *= -1  # moving apart
    for _ in range(20):
        u = rng.uniform(m.u_min, m.u_max)
        for i in range(2):
            out = flt.filter(i, away, u)
            assert out.mode == PASS and not out.intervened
            assert np.max(np.abs(out.u - u)) <= 1e-9 and out.delta == 0.0
    # a lone robot (nothing sensed within the radius) passes too
    lone = np.array([x0[0], x0[0] + np.r_[[100.0], np.zeros(m.nx - 1)]])
    assert flt.filter(0, lone, m.u_max).mode == PASS


def _independent_least_change(m, x, i, u_nom, cfg):
    """The filter's problem written again from its definition and solved as a nonlinear program
    (SLSQP): min |(u - u_nom)/range|^2 s.t. h(next) >= need, inside the input box."""
    d_safe, dec = R_MIN + cfg.buffer, cfg.brake * m.brake_decel

    def kin(s):
        p, v = m.kinematics(s)
        return np.asarray(p, float), np.asarray(v, float)

    def h(si, sj):
        pi, vi = kin(si)
        pj, vj = kin(sj)
        d = np.linalg.norm(pi - pj)
        n = (pi - pj) / d
        return d - d_safe - (max(-n @ vi, 0) * np.linalg.norm(vi) + max(n @ vj, 0) * np.linalg.norm(vj)) / (2 * dec)

    j = 1 - i
    h_now = h(x[i], x[j])
    xj1 = x[j]  # robot i answers for its own motion: j held where it is
    need = h_now - 0.5 * cfg.gamma * max(h_now, 0.0)
    need = min(need, h(m.step(x[i], np.clip(m.fallback(x[i]), m.u_min, m.u_max)), xj1))
    scale = m.u_max - m.u_min
    res = minimize(
        lambda u: float(np.sum(((u - u_nom) / scale) ** 2)), np.clip(m.fallback(x[i]), m.u_min, m.u_max), method="SLSQP",
        bounds=list(zip(m.u_min, m.u_max)), constraints=[{"type": "ineq", "fun": lambda u: h(m.step(x[i], u), xj1) - need}],
        options={"ftol": 1e-12, "maxiter": 500},
    )
    assert res.success, res.message
    return res.x


@pytest.mark.parametrize("name", ["dubins", "double_integrator"])
def test_the_change_is_the_least_one(name):
    m, x0, push = _head_on(name)
    flt = SafetyFilter(m, R_MIN, CFG)
    x = x0.copy()
    pos = len(m.pos_idx)
    x[0, :pos] = [-0.9, 0.02]  # 1.8 m apart, closing fast: the pushing command is unsafe
    x[1, :pos] = [0.9, -0.02]
    out = flt.filter(0, x, push[0])
    assert out.mode == FILTER
    ref = _independent_least_change(m, x, 0, np.clip(push[0], m.u_min, m.u_max), CFG)
    print(f"{name}: filter {out.u}, independent NLP {ref}")
    assert np.allclose(out.u, ref, atol=1e-4)


def test_no_solution_means_braking(monkeypatch):
    m, x0, push = _head_on("dubins")
    flt = SafetyFilter(m, R_MIN, CFG)
    x = x0.copy()
    x[0, :2], x[1, :2] = [-0.9, 0.0], [0.9, 0.0]
    monkeypatch.setattr(flt, "_qp", lambda *a: None)  # the QP reports no solution
    out = flt.filter(0, x, push[0])
    assert out.mode == BRAKE and out.intervened
    assert np.array_equal(out.u, np.clip(m.fallback(x[0]), m.u_min, m.u_max))
    assert out.u[0] == -m.a_max and out.u[1] == 0.0


def test_deployed_message_path_gives_the_in_process_command():
    """The agent process sends safe_command's u with the filter's report in the cmd message; the
    sim decodes it (swarm/core/wire.py) and applies what run_mpc applies for the same inputs."""
    m, x0, push = _head_on("dubins")
    flt = SafetyFilter(m, R_MIN, CFG)
    x = x0.copy()
    x[0, :2], x[1, :2] = [-1.2, 0.02], [1.2, -0.02]
    u_in, out_in = safe_command(flt, 0, x, push[0], True)  # in-process (swarm/run/inproc.run_mpc)
    u_dep, out_dep = safe_command(SafetyFilter(m, R_MIN, CFG), 0, x, push[0], True)  # the agent process's own filter
    payload = {"u": u_dep, "x": np.zeros((41, 4)), "t": 0.0, "step": 3, "ok": True, **outcome_fields(out_dep, push[0])}
    env = decode(encode("cmd", "r", 0, "sim", 7, 1, payload), run="r", key="swarm/r/cmd/0", shapes=Shapes(40, 4, 2, n=2))
    got = outcome_of(env.payload)
    assert out_in.mode == FILTER and got.mode == out_in.mode
    assert np.array_equal(env.payload["u"], u_in) and np.array_equal(got.u, u_in)
    assert got.delta == out_in.delta
    # a failed local solve is not filtered (the sim applies the fallback), nor is a run without it
    assert safe_command(flt, 0, x, push[0], False)[1] is None
    assert safe_command(None, 0, x, push[0], True)[1] is None and outcome_fields(None, push[0]) == {}


def test_bad_parameters_are_refused():
    for kw in ({"gamma": 0.0}, {"gamma": 1.5}, {"brake": 0.0}, {"buffer": -0.1}, {"radius": 0.0}, {"sqp_steps": 0}):
        with pytest.raises(ConfigError):
            SafetyConfig(**kw)
    with pytest.raises(ConfigError, match="--safety"):
        SafetyConfig.of("maybe")
    assert SafetyConfig.of("on").enabled and not SafetyConfig.of("off").enabled


def test_a_robot_at_rest_is_not_relied_on():
    """Shared responsibility must not count on a robot that cannot help: a car standing still
    owes nothing, the one closing in on it answers for all of its closing and stops in time
    (the case a deployed run under load met: the mover braked for half and hit the stander)."""
    m = DubinsCar(0.075)
    x = np.array([[0.0, 0.0, 0.0, 0.0], [1.8, 0.02, np.pi, 1.4]])
    coast = [np.zeros(2), np.zeros(2)]
    off, _ = _fly(m, x, coast, None, steps=40)
    on, _ = _fly(m, x, coast, SafetyFilter(m, R_MIN, CFG), steps=40)
    print(f"stander and mover: min separation without the filter {off:.3f}, with it {on:.3f}")
    assert off < R_MIN <= on
