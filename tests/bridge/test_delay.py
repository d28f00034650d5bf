"""The delay model: frequencies, bounds, keyed determinism."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from bridge.delay import DelayConfig, DelayModel
from swarm.core.errors import ConfigError


def _draw(cfg: DelayConfig, n_it: int = 400, n: int = 6):
    m = DelayModel(cfg)
    for t in range(n_it):
        for rnd in ("lg", "gl"):
            for s in range(n):
                for d in range(n):
                    if s != d:
                        m.decide(rnd, s, d, t)
    return m.log


@pytest.mark.parametrize("p,dmax", [(0.2, 1), (0.4, 2), (0.6, 2), (0.8, 3)])
def test_frequency_and_bound(p, dmax):
    log = _draw(DelayConfig(p, dmax, 0.0, seed=3))
    n = len(log)
    delayed = sum(d.delay > 0 for d in log)
    # binomial: 5 standard deviations
    assert abs(delayed / n - p) <= 5 * np.sqrt(p * (1 - p) / n)
    assert max(d.delay for d in log) <= dmax
    c = Counter(d.delay for d in log if d.delay > 0)
    assert set(c) == set(range(1, dmax + 1))
    for k in range(1, dmax + 1):  # uniform on 1..dmax
        q = 1 / dmax
        assert abs(c[k] / delayed - q) <= 5 * np.sqrt(q * (1 - q) / delayed)


def test_drop_frequency():
    log = _draw(DelayConfig(0.0, 0, 0.1, seed=1), n_it=200)
    f = sum(d.dropped for d in log) / len(log)
    assert abs(f - 0.1) <= 5 * np.sqrt(0.09 / len(log))


def test_keyed_not_sequential():
    cfg = DelayConfig(0.5, 2, 0.1, seed=9)
    a, b = DelayModel(cfg), DelayModel(cfg)
    fwd = [a.decide("lg", 1, 2, t) for t in range(50)]
    bwd = [b.decide("lg", 1, 2, t) for t in reversed(range(50))][::-1]
    assert fwd == bwd
    # a different seed changes the realisation somewhere
    other = [DelayModel(DelayConfig(0.5, 2, 0.1, seed=10)).decide("lg", 1, 2, t) for t in range(50)]
    assert other != fwd


def test_own_link_never_delayed():
    m = DelayModel(DelayConfig(1.0, 2, 1.0, seed=0))
    assert all(m.decide("lg", 3, 3, t).delay == 0 and not m.decide("gl", 3, 3, t).dropped for t in range(20))


@pytest.mark.parametrize(
    "kw,name",
    [({"delay_prob": 1.5}, "delay_prob"), ({"drop_prob": -0.1}, "drop_prob"), ({"delay_prob": 0.3, "max_delay": 0}, "max_delay"), ({"seed": -1}, "seed")],
)
def test_bad_config(kw, name):
    with pytest.raises(ConfigError, match=name):
        DelayConfig(**kw)
