"""FC-Opt as Luis et al. formulate it (`fc-hard`): collision rows against the neighbours' previous
predictions kept hard; a QP they make infeasible is not relaxed into a colliding plan, the robot
takes its fallback. Checked on the plans the agents keep, against the rows each was given."""

from __future__ import annotations

import numpy as np

from agent.fc import FCAgent
from agent.local_qp import LocalQP
from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from swarm.run import inproc
from swarm.run.spec import RecedingHorizon

TOL = 1e-5  # m: the solvers' tolerance is far below it


def _run_checked(monkeypatch, soft: float | None) -> dict:
    """Run the 8-car circle under delay with FC-Opt; for every local update, the largest
    violation of a row it was given by the plan it keeps when its solve succeeded."""
    seen = {"updates": 0, "active_rows": 0, "kept_violation": 0.0, "failed": 0}
    orig_rows, orig_update = LocalQP.set_fixed_rows, FCAgent.local_update

    def rows(self, normals, rhs, active):
        self._given = (np.array(normals), np.array(rhs), np.array(active))
        return orig_rows(self, normals, rhs, active)

    def update(self, t):
        self.qp._given = None
        out = orig_update(self, t)
        seen["updates"] += 1
        if self.qp._given is None:
            return out
        n, rhs, active = self.qp._given
        seen["active_rows"] += int(active.sum())
        if not self.last_ok:
            seen["failed"] += 1  # the sim applies the robot's fallback, not this plan
            return out
        p = self.X[0][1:][:, np.array(self.model.pos_idx)]  # the kept plan's knots 1..K
        lhs = np.einsum("okd,kd->ok", n, p)
        if active.any():
            seen["kept_violation"] = max(seen["kept_violation"], float((rhs - lhs)[active].max()))
        return out

    monkeypatch.setattr(LocalQP, "set_fixed_rows", rows)
    monkeypatch.setattr(FCAgent, "local_update", update)
    cfg = RecedingHorizon(scenario="circle", method="fc", delay=DelayConfig(0.6, 2, 0.0, 0), backend="kinematic", time_limit=3.0,
                          safety=SafetyConfig(), soft_collisions=soft)
    seen["summary"] = inproc.run_mpc(cfg).summary
    return seen


def test_hard_fc_opt_never_keeps_a_plan_that_violates_a_row_it_was_given_while_the_soft_one_does(monkeypatch):
    hard = _run_checked(monkeypatch, None)
    assert hard["updates"] >= 8 * 30 and hard["active_rows"] > 100  # rows were active: the check bit
    assert hard["kept_violation"] <= TOL
    # the same check on the shared soft rows finds kept plans that violate them: it can fail
    soft = _run_checked(monkeypatch, 1000.0)
    assert soft["kept_violation"] > 1e-3 and soft["failed"] == 0
    # every failed hard solve is a fallback step in the run's own count (FC-Opt: one solve per step)
    assert hard["summary"]["fallbacks"] == hard["failed"]


def test_fc_hard_is_its_own_trial_beside_fc():
    from swarm.experiments.spec import build_trials, load_spec

    trials = build_trials(load_spec("mpc-circle-fc"))
    hard = [t for t in trials if t.method == "fc-hard"]
    soft = [t for t in trials if t.method == "fc"]
    assert len(hard) == len(soft) == 30
    assert all(t.schedule.method == "fc" and t.schedule.soft_collisions is None and t.key.endswith("|hard") for t in hard)
    assert all(t.schedule.soft_collisions == 1000.0 and "|hard" not in t.key for t in soft)
    # the soft rows keep the published keys (docs/experiments/safety/mpc-circle/trials.csv)
    assert "circle|fc|0.6|2|3|kinematic|piqp" in {t.key for t in soft}
