"""Every penalty policy against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from agent.policies import ResidualBalancing, make_policy
from swarm.core.errors import ConfigError


def test_delay_aware():
    p = make_policy("da", 0.1, 0.001, 2)
    rho, mu = p.local(np.array([0, 1, 2, 3]))
    np.testing.assert_allclose(rho, [0.1, 0.05, 0.1 / 3, 0.025])
    np.testing.assert_allclose(mu, [0.001, 0.0005, 0.001 / 3, 0.00025])
    rh, mh = p.global_weights(np.array([0, 2]), np.array([9.0, 9.0]), np.array([9.0, 9.0]))
    np.testing.assert_allclose(rh, [0.1, 0.1 / 3])
    assert not p.equal_weights_in_avg()


def test_lower_bound_and_fixed():
    lb = make_policy("lb", 0.1, 0.001, 2)
    np.testing.assert_allclose(lb.local(np.array([0, 5]))[0], [0.1 / 3, 0.1 / 3])
    np.testing.assert_allclose(lb.global_weights(np.array([0, 5]), None, None)[1], [0.001 / 3] * 2)
    assert lb.equal_weights_in_avg()
    assert np.all(make_policy("lb", 0.1, 0.001, 0).local(np.array([0]))[0] == 0.1)
    fp = make_policy("fp", 0.1, 0.001, 2)
    np.testing.assert_allclose(fp.local(np.array([0, 2]))[0], [0.1, 0.1])


def test_residual_balancing():
    rb = ResidualBalancing(0.1, 0.001)
    rb.observe(primal=11.0, dual=1.0)  # r > 10 s: x2
    np.testing.assert_allclose(rb.local(np.array([0]))[0], [0.2])
    np.testing.assert_allclose(rb.local(np.array([0]))[1], [0.002])
    rb.observe(primal=1.0, dual=5.0)  # neither: unchanged
    np.testing.assert_allclose(rb.local(np.array([0]))[0], [0.2])
    rb.observe(primal=1.0, dual=10.5)  # s > 10 r: /2
    rb.observe(primal=1.0, dual=10.5)
    np.testing.assert_allclose(rb.local(np.array([0]))[0], [0.05])
    for _ in range(20):
        rb.observe(primal=1.0, dual=100.0)
    np.testing.assert_allclose(rb.local(np.array([0]))[0], [0.001])  # clipped at rho_base/100
    rh, _ = rb.global_weights(np.array([0, 1]), np.array([0.3, 0.7]), np.array([1.0, 1.0]))
    np.testing.assert_allclose(rh, [0.3, 0.7])  # the sender's rho


def test_bad_policy():
    with pytest.raises(ConfigError, match="method"):
        make_policy("xx", 0.1, 0.001, 1)
    with pytest.raises(ConfigError):
        make_policy("da", -0.1, 0.001, 1)
