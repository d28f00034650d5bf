"""The benchmark compares like with like: the CVXPY replay solves the same problems."""

from __future__ import annotations

import numpy as np
import pytest

from agent.local_qp import OsqpSettings, SolverConfig
from bridge.delay import DelayConfig
from swarm.bench.inproc import _cvxpy_replay, _engine, _Recorder

pytest.importorskip("cvxpy")


def test_cvxpy_replay_solves_the_same_local_problems():
    _, agents, eng = _engine(8, 4, DelayConfig(0.4, 2, 0.0, 0), SolverConfig("osqp", OsqpSettings(eps_abs=1e-8, eps_rel=1e-8)))
    rec = _Recorder(agents[0].qp)
    eng.run(1)
    sols: list = []
    _cvxpy_replay(agents[0], rec.log[1:4], sols)
    for ours, theirs in zip(rec.solutions[1:4], sols):
        assert np.abs(ours - theirs).max() < 1e-3
    assert len(sols) == 3
