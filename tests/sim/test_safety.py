"""The collision judge and the safety log (sim/safety.py): separations and close pairs against
hand-computed distances, and the log's counts, window and summary against a hand tally."""

from __future__ import annotations

import numpy as np
import pytest

from agent.safety import BRAKE, FILTER, PASS, SafetyOutcome
from sim.safety import SafetyLog, separation


def _out(mode: str, delta: float = 0.0, ms: float = 1.0) -> SafetyOutcome:
    return SafetyOutcome(u=np.zeros(2), mode=mode, delta=delta, ms=ms, h_min=np.inf)


def test_separation_planar_by_hand():
    # (px, py, theta, v): robots at (0,0), (3,4), (0.3,0.4), (0,0.45)
    x = np.array([[0.0, 0.0, 1.0, 9.0], [3.0, 4.0, 0.0, 0.0], [0.3, 0.4, 0.0, 0.0], [0.0, 0.45, 0.0, 0.0]])
    d, close = separation(x, (0, 1), 0.6)
    # pairs: 01 5, 02 0.5, 03 0.45, 12 4.5, 13 sqrt(9+12.6025), 23 sqrt(0.09+0.0025)=0.3041
    assert d == pytest.approx(np.hypot(0.3, 0.05), abs=1e-12)
    assert close == {(0, 2), (0, 3), (2, 3)}


def test_separation_is_strict_and_ignores_non_position_states():
    x = np.array([[0.0, 0.0, 5.0, 5.0], [0.5, 0.0, -5.0, -5.0]])  # exactly r_min apart, velocities differ
    d, close = separation(x, (0, 1), 0.5)
    assert d == pytest.approx(0.5)
    assert close == set()  # closer than r_min is a collision; at r_min is not


def test_separation_in_space_uses_all_three_position_axes():
    x = np.zeros((2, 9))
    x[1, :3] = [0.2, 0.2, 0.4]  # planar distance 0.28 < 0.5, 3D distance 0.49 < 0.5
    d, close = separation(x, (0, 1, 2), 0.5)
    assert d == pytest.approx(np.sqrt(0.24))
    assert close == {(0, 1)}
    x[1, 2] = 1.0
    d, close = separation(x, (0, 1, 2), 0.5)
    assert d == pytest.approx(np.sqrt(1.08)) and close == set()


def test_safety_log_summary_by_hand():
    log = SafetyLog(3)
    log.add(0, 0, _out(PASS, 0.0, 1.0))
    log.add(0, 1, _out(FILTER, 0.2, 2.0))
    log.add(1, 1, _out(BRAKE, 0.6, 3.0))
    log.add(1, 0, _out(PASS, 0.0, 4.0))
    s = log.summary([1])
    assert s["filtered"] == 4
    assert s["interventions"] == 2 and s["brakes"] == 1
    assert s["interventions_by_robot"] == [0, 2, 0]
    assert s["delta_mean"] == pytest.approx(0.4) and s["delta_max"] == pytest.approx(0.6)
    assert s["ms_median"] == pytest.approx(2.5)
    assert s["ms_p99"] == pytest.approx(3.97)  # linear interpolation at rank 0.99 * 3 = 2.97
    assert s["deadlocks"] == 1 and s["deadlocked"] == [1]


def test_safety_log_empty_summary():
    s = SafetyLog(2).summary([])
    assert s["filtered"] == 0 and s["interventions"] == 0 and s["interventions_by_robot"] == [0, 0]
    assert s["delta_mean"] == 0.0 and s["delta_max"] == 0.0
    assert s["ms_median"] is None and s["ms_p99"] is None


def test_recent_interventions_counts_changed_commands_in_the_window():
    log = SafetyLog(2)
    for s in range(10):
        log.add(s, 0, _out(FILTER if s % 2 == 0 else PASS))  # robot 0 filtered on even steps
        log.add(s, 1, _out(BRAKE if s < 3 else PASS))  # robot 1 braked early on only
    # window of 4 before step 10: steps 6..9 -> robot 0 at 6 and 8, robot 1 none
    assert log.recent_interventions(10, 4).tolist() == [2, 0]
    # window of 10 before step 10: every step
    assert log.recent_interventions(10, 10).tolist() == [5, 3]
