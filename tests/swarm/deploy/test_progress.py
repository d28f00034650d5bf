"""The live view: its clocks move on their own, and an agent that falls behind is named."""

from __future__ import annotations

import io
import time

from rich.console import Console

from swarm.deploy.live import LiveRun
from swarm.deploy.progress import ProgressView
from swarm.recorder.iteration import IterationRecord


def _rec(t: int, late: bool, compute_ms: float) -> IterationRecord:
    return IterationRecord(t, 1.0, 0.1, (0,), (0,), (3.0,), compute_ms, 1.0, late, 0, t, t)


def _text(view: ProgressView) -> str:
    out = io.StringIO()
    Console(file=out, width=200, color_system=None).print(view.render())
    return out.getvalue()


def test_a_late_agent_gets_a_warning_row_with_its_compute_and_the_period():
    lv = LiveRun(2)
    lv.metrics[0] = {t: _rec(t, False, 40.0) for t in range(12)}
    lv.metrics[1] = {t: _rec(t, t in (9, 11), 210.0 if t == 11 else 50.0) for t in range(12)}
    view = ProgressView(lv, "r", True, False, 30, "da N=2", lambda: {}, period_ms=150.0)
    text = _text(view)
    assert "agent 1 behind: 2 of its last 10 iterations late, compute 210 ms vs period 150 ms" in text
    assert "agent 0 behind" not in text


def test_the_clocks_give_wall_and_sim_time_and_the_real_time_factor():
    lv = LiveRun(1)
    lv.sim_state = {"step": 20, "t": 1.5}
    view = ProgressView(lv, "r", False, True, 0, "circle da N=1", lambda: {})
    assert view.clocks() == ""  # not started
    view.t0 = time.monotonic() - 3.0
    c = view.clocks()
    assert c.startswith("wall 3s  sim 1.50s  (0.5") and c.endswith("x real time)"), c
