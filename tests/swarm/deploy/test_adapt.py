"""Lengthening a lock-step run's period (swarm/deploy/adapt.py): due when more than the threshold
of the last window's agent-iterations were late, once per window, never past its bounds."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from swarm.core.errors import ConfigError
from swarm.deploy.adapt import PeriodAdapter


def _metrics(late_by_step: dict[int, int], agents: int = 4, iters: int = 10) -> dict:
    """agent -> iteration -> record; in step s the first late_by_step[s] agent-iterations were late."""
    m: dict = {i: {} for i in range(agents)}
    for s, n_late in late_by_step.items():
        k = 0
        for t in range(s * iters, (s + 1) * iters):
            for i in range(agents):
                m[i][t] = SimpleNamespace(late=k < n_late)
                k += 1
    return m


def test_lateness_over_the_threshold_lengthens_the_period_once_per_window():
    a = PeriodAdapter(130_000_000, 10)
    assert a.check(_metrics({s: 0 for s in range(6)}), 6) is None  # on time
    assert a.check(_metrics({s: 4 for s in range(6)}), 6) is None  # 20 of 200 late: 10 %, not more
    m = _metrics({s: 5 for s in range(6)})  # 25 of 200 (steps 1-5): 12.5 %
    ch = a.check(m, 6)
    assert ch is not None and (ch.from_ns, ch.to_ns, ch.late, ch.of, ch.step) == (130_000_000, 195_000_000, 25, 200, 5)
    assert a.period_ns == 195_000_000 and "130 ms -> 195 ms after step 5" in ch.say()
    # the lateness under the old period does not count against the new one: a window later, again
    assert a.check(_metrics({s: 5 for s in range(12)}), 8) is None
    assert a.check(_metrics({s: 5 for s in range(13)}), 12) is not None and a.period_ns == 295_000_000  # rounded up to 5 ms


def test_no_step_yet_a_window_not_full_and_the_bounds():
    a = PeriodAdapter(100_000_000, 10, max_changes=1, max_ns=120_000_000)
    assert a.check({}, None) is None and a.check(_metrics({0: 40}), 1) is None  # window of 5 steps not yet there
    assert a.check(_metrics({s: 40 for s in range(6)}), 6).to_ns == 120_000_000  # capped at max_ns
    assert a.check(_metrics({s: 40 for s in range(20)}), 20) is None  # at most max_changes
    with pytest.raises(ConfigError):
        PeriodAdapter(100_000_000, 10, factor=1.0)
