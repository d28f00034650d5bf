"""The live view: its clocks move on their own, an agent that falls behind is named, an MPC run
shows its step total, the most wall time left and its task's own progress (deliveries in the
warehouse)."""

from __future__ import annotations

import io
import time

from rich.console import Console

from sim.scenarios.mpc import make_scenario
from swarm.deploy.live import LiveRun
from swarm.deploy.progress import ProgressView
from swarm.recorder.iteration import MetricsRecord


def _rec(t: int, late: bool, compute_ms: float) -> MetricsRecord:
    return MetricsRecord(t, 1.0, 0.1, (0,), (0,), (3.0,), compute_ms, 1.0, late, 0, t, t)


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


def _mpc_view(scenario: str, n: int, state: dict, time_limit: float | None = None, enabled: bool = False) -> ProgressView:
    sc = make_scenario(scenario, n)
    if time_limit is not None:
        sc.time_limit = time_limit
    lv = LiveRun(n)
    lv.sim_state = state
    view = ProgressView(lv, "r", enabled, True, 0, f"{scenario} da N={n}", lambda: {})
    view.set_task(sc)
    return view


def test_the_warehouse_counts_deliveries_against_what_its_task_needs():
    # the sim's count is of deliveries there: it once read "reached 16/8" (16 deliveries, 8 robots)
    view = _mpc_view("warehouse", 8, {"step": 300, "t": 22.5, "reached": 11, "fallbacks": 2})
    title = view.render().title
    assert "step 300/800  t=22.50s  delivered 11/16  fallbacks 2" in title, title  # 60 s / 0.075 s; 2 deliveries x 8 robots
    assert "reached" not in title


def test_the_live_line_gives_the_step_total_and_the_most_wall_time_left():
    view = _mpc_view("circle", 3, {"step": 10, "t": 0.75, "reached": 1, "fallbacks": 0}, time_limit=1.0)
    assert view.left() == ""  # not started: no mean yet
    view.t0 = time.monotonic() - 20.0  # 2 s per step so far, 4 of 14 steps to go
    assert view.head() == "step 10/14  t=0.75s  reached 1/3  fallbacks 0"
    assert view.left() == "at most 8s left (2.00 s/step)"
    title = view.render().title
    assert "step 10/14" in title and title.endswith("at most 8s left (2.00 s/step)"), title
    view.live.sim_state = {"step": 14, "t": 1.05, "reached": 3, "fallbacks": 0, "done": True}
    assert view.left() == ""  # over
    view.t0 = time.monotonic() - 260.0
    assert "sim 1.05s  (0.004x real time)" in view.clocks()  # not 0.00x: a slow run still says how slow


def test_the_plain_progress_line_says_the_same(capsys):
    view = _mpc_view("drones", 10, {"step": 20, "t": 1.5, "reached": 0, "fallbacks": 0}, enabled=True)
    view.t0 = time.monotonic() - 130.0  # 6.5 s per step, as 10 drones take on 2 cores
    view.update()
    line = capsys.readouterr().out.strip()
    assert line.startswith("step 20/266  t=1.50s  reached 0/10  fallbacks 0  wall 130s  sim 1.50s  (0.01x real time)"), line  # 19.9 s / 0.075 s
    assert line.endswith("at most 26m39s left (6.50 s/step)"), line
