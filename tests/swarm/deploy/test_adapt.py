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


def _worked(late_by_step: dict[int, int], cpu_ms: float, agents: int = 4, iters: int = 10, capped_from: int | None = None) -> dict:
    """Reports with their CPU; from iteration `capped_from` on, every solve cut at its deadline."""
    m = _metrics(late_by_step, agents, iters)
    cut = lambda t: int(capped_from is not None and t >= capped_from)
    return {i: {t: SimpleNamespace(late=r.late, cpu_ms=cpu_ms, capped=cut(t)) for t, r in recs.items()} for i, recs in m.items()}


def test_a_run_that_keeps_its_period_with_work_to_spare_gets_a_shorter_one_down_to_its_work():
    # 4 agents of 7 ms CPU each per iteration on 2 cores: 14 ms of wall at best, / 0.7 (the global
    # phase) = 20 ms; from 100 ms at most x0.8 per change, once per window
    a = PeriodAdapter(100_000_000, 10, cores=2, global_at=0.7)
    ch = a.check(_worked({s: 0 for s in range(6)}, 7.0), 6)
    assert ch is not None and (ch.from_ns, ch.to_ns) == (100_000_000, 80_000_000) and "fits the shorter one" in ch.say()
    assert a.check(_worked({s: 0 for s in range(8)}, 7.0), 8) is None  # a window since the change first
    steps = {s: 0 for s in range(80)}
    seen = [a.period_ns]
    for at in range(12, 80, 6):
        if a.check(_worked(steps, 7.0), at) is not None:
            seen.append(a.period_ns)
    # x0.8 rounded up to 5 ms each window (the work would allow 20 ms), at most max_shorter = 6 times
    assert seen == [80_000_000, 65_000_000, 55_000_000, 45_000_000, 40_000_000, 35_000_000]
    # never below the work: 4 agents x 30 ms / 2 cores / 0.7 = 85.7 ms -> 90 ms, then no further
    c = PeriodAdapter(100_000_000, 10, cores=2, global_at=0.7)
    assert c.check(_worked({s: 0 for s in range(6)}, 30.0), 6).to_ns == 90_000_000
    assert c.check(_worked({s: 0 for s in range(20)}, 30.0), 20) is None
    # a late share above 0.5 % keeps it; without the agents' CPU (older reports) or the cores, never shorter
    b = PeriodAdapter(100_000_000, 10, cores=2)
    assert b.check(_worked({s: 2 for s in range(6)}, 7.0), 6) is None  # 10 of 200 late: 5 %
    assert PeriodAdapter(100_000_000, 10, cores=2).check(_metrics({s: 0 for s in range(6)}), 6) is None
    assert PeriodAdapter(100_000_000, 10).check(_worked({s: 0 for s in range(6)}, 7.0), 6) is None


def test_lengthening_and_shortening_have_their_own_caps():
    a = PeriodAdapter(100_000_000, 10, cores=2, max_changes=1, max_shorter=1)
    assert a.check(_worked({s: 40 for s in range(6)}, 7.0), 6).to_ns == 150_000_000
    assert a.check(_worked({s: 40 for s in range(20)}, 7.0), 20) is None  # lengthened once: no more
    ch = a.check(_worked({s: 0 for s in range(30)}, 7.0), 30)
    assert ch is not None and ch.to_ns == 120_000_000
    assert a.check(_worked({s: 0 for s in range(40)}, 7.0), 40) is None  # shortened once: no more


def test_a_shortening_that_cuts_solves_is_taken_back_and_the_period_settles():
    # 100 -> 80 ms (quiet window); the next window's solves are cut at their deadline: back to
    # 80's predecessor, 100 ms, and no more shortening however quiet the run is after it
    a = PeriodAdapter(100_000_000, 10, cores=2, global_at=0.7)
    assert a.check(_worked({s: 0 for s in range(6)}, 7.0), 6).to_ns == 80_000_000
    ch = a.check(_worked({s: 0 for s in range(13)}, 7.0, capped_from=70), 13)
    assert ch is not None and (ch.from_ns, ch.to_ns) == (80_000_000, 100_000_000) and ch.capped == 4 * 50 and "back to the last period" in ch.say()
    assert all(a.check(_worked({s: 0 for s in range(at + 1)}, 7.0), at) is None for at in range(20, 80, 6))
    # a shorter period that keeps quiet for a window is the good one: a later cut goes back to it
    b = PeriodAdapter(100_000_000, 10, cores=2, global_at=0.7)
    assert b.check(_worked({s: 0 for s in range(6)}, 7.0), 6).to_ns == 80_000_000
    assert b.check(_worked({s: 0 for s in range(13)}, 7.0), 13).to_ns == 65_000_000
    assert b.check(_worked({s: 0 for s in range(20)}, 7.0, capped_from=150), 20).to_ns == 80_000_000
    # reports without caps (an older agent's) never shorten it
    old = {i: {t: SimpleNamespace(late=False, cpu_ms=7.0, capped=None) for t in recs} for i, recs in _metrics({s: 0 for s in range(6)}).items()}
    assert PeriodAdapter(100_000_000, 10, cores=2).check(old, 6) is None
