"""The one shared trajectory-optimisation configuration, used by every method alike.

The paper leaves cost weights, collision margin, solver tolerances and N unreported.
They were chosen once, for all methods, by scripts/sweep_shared_params.py (results in
docs/sweeps/trajopt_shared_params.md); nothing here is tuned per method or per seed.
"""

from __future__ import annotations

from dataclasses import dataclass

from agent.admm import ADMMConfig
from agent.local_qp import SolverConfig
from sim.scenarios.trajopt import CircleSwapConfig, CostWeights

__all__ = ["SHARED", "SharedParams"]


@dataclass(frozen=True)
class SharedParams:
    scenario: CircleSwapConfig
    admm: ADMMConfig

    def scenario_kwargs(self) -> dict:
        return {f: getattr(self.scenario, f) for f in self.scenario.__dataclass_fields__}

    def admm_kwargs(self) -> dict:
        return {f: getattr(self.admm, f) for f in self.admm.__dataclass_fields__}


# cost scale 0.3 of (q_pos=1, r=0.1, qf=100) and margin 0.05 m: the sweep's choice
# (every method succeeds at P=0; most successes at P=0.6, 12/12), docs/sweeps
SHARED = SharedParams(
    scenario=CircleSwapConfig(cost=CostWeights(q_pos=0.3, q_vel=0.0, r=0.03, qf_pos=30.0, qf_vel=30.0)),
    # local QPs: warm OSQP capped at 25 iterations, PIQP for the solves that reach the cap
    # (docs/sweeps/solver.md: mean 0.58x, p95 0.43x the OSQP path's)
    admm=ADMMConfig(margin=0.05, solver=SolverConfig("hybrid")),
)
