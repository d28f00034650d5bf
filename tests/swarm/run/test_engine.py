"""In-process engine: determinism, and the staleness agents measure equals the delays applied."""

from __future__ import annotations

import numpy as np

from agent.admm import ADMMConfig
from bridge.delay import DelayConfig, DelayModel
from swarm.run.build import build_agents
from swarm.run.engine import Engine
from tests.conftest import radial_problem


def _run(method="da", seed=4, p=0.6, dmax=2, iters=12, drop=0.0):
    prob = radial_problem(n=4, K=8)
    cfg = ADMMConfig(method=method, r_min=prob.r_min, d_max=dmax, sqp_steps=1)
    agents = build_agents(prob, cfg)
    eng = Engine(agents, DelayModel(DelayConfig(p, dmax, drop, seed)))
    eng.run(iters)
    return eng, agents


def test_deterministic_for_a_seed():
    e1, a1 = _run()
    e2, a2 = _run()
    x1 = np.stack([a.plan()[0] for a in a1])
    x2 = np.stack([a.plan()[0] for a in a2])
    np.testing.assert_array_equal(x1, x2)
    e3, a3 = _run(seed=5)
    assert not np.array_equal(x1, np.stack([a.plan()[0] for a in a3]))


def _expected_staleness(log, rnd, src, dst, t):
    got = [d.it for d in log if d.round == rnd and d.src == src and d.dst == dst and not d.dropped and d.it + d.delay <= t]
    return t - (max(got) if got else -1)


def test_measured_staleness_equals_applied_delays():
    for drop in (0.0, 0.2):
        eng, agents = _run(drop=drop)
        log = eng.delay.log
        n_checked = 0
        for t, per_agent in enumerate(eng.stats):
            for a, st in zip(agents, per_agent):
                exp_gl = [_expected_staleness(log, "gl", j, a.id, t) for j in a.nbrs[1:]]
                exp_lg = [_expected_staleness(log, "lg", h, a.id, t) for h in a.holders if h != a.id]
                assert st.stale_gl == exp_gl
                assert st.stale_lg == exp_lg
                n_checked += len(exp_gl)
        assert n_checked > 0
        vals = [v for it in eng.stats for s in it for v in s.stale_gl]
        assert max(vals) > 0
        if drop == 0.0:
            assert max(vals) <= 2  # never beyond d_max without drops


def test_message_accounting():
    eng, agents = _run(drop=0.2)
    assert eng.sent == eng.delivered + eng.dropped + sum(len(v) for v in eng._queue.values())
