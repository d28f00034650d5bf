"""The runtime's own cost, from the agents' CPU per iteration: the compute bound of a control step
(the agents' CPU for its iterations over the cores) and the step's wall time over it."""

from __future__ import annotations

import pytest

from swarm.recorder.iteration import MetricsRecord
from swarm.recorder.summary import cpu_timings


def _rec(t: int, cpu: float | None) -> MetricsRecord:
    return MetricsRecord(t, 0.0, 0.0, (), (), (), 0.0, 0.0, False, 0, 0, 0, cpu)


def test_the_bound_is_the_steps_cpu_summed_over_agents_over_the_cores():
    # 2 agents, 2 iterations per step, 2 steps: step 0 costs 4+6+5+5 = 20 ms of CPU, step 1 costs 2+2+3+3 = 10
    metrics = {0: {0: _rec(0, 4.0), 1: _rec(1, 6.0), 2: _rec(2, 2.0), 3: _rec(3, 2.0)},
               1: {0: _rec(0, 5.0), 1: _rec(1, 5.0), 2: _rec(2, 3.0), 3: _rec(3, 3.0)}}
    out = cpu_timings(metrics, cores=2, iters_per_step=2, step_ms=30.0)
    assert out["compute_bound_ms_mean"] == pytest.approx((20 + 10) / 2 / 2)  # 7.5 ms per step on 2 cores
    assert out["step_over_bound"] == pytest.approx(30.0 / 7.5)
    assert out["cpu_ms_median"] == pytest.approx(3.5) and out["cores"] == 2
    assert out["cpu_ms_p99"] == pytest.approx(6.0 - 0.07 * (6.0 - 5.0))  # numpy's linear interpolation at 99 %


def test_an_old_recording_without_cpu_has_no_bound():
    out = cpu_timings({0: {0: _rec(0, None)}}, cores=2, iters_per_step=1, step_ms=10.0)
    assert out["cpu_ms_median"] is None and out["compute_bound_ms_mean"] is None and out["step_over_bound"] is None
