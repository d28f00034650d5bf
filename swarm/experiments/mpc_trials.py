"""One receding-horizon trial per row: scenario x method x delay condition x seed (in-process)."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.qp_solvers import SolverConfig
from bridge.delay import DelayConfig
from swarm.experiments.zenoh_trials import ZenohOptions, up_trial_summary
from swarm.run.inproc import run_mpc
from swarm.run.spec import RecedingHorizon

__all__ = ["MPCTrial", "run_mpc_trial", "MPC_FIELDS", "read_mpc_rows"]

MPC_FIELDS = [
    "key", "scenario", "method", "delay_prob", "max_delay", "seed", "success", "collisions", "min_separation",
    "makespan_s", "sim_time_s", "fallbacks", "solver_failures", "deliveries", "deadlocks", "mean_primal", "mean_dual",
    "staleness_mean", "solve_ms_median", "mpc_step_ms_mean", "wall_s", "solver",
]


@dataclass(frozen=True)
class MPCTrial:
    scenario: str
    method: str
    delay: DelayConfig
    backend: str = "kinematic"
    margin: float | None = None  # None: the scenario's (the shared value)
    zenoh: ZenohOptions | None = None  # None: the in-process engine and sim; else a `swarm up` tree
    solver: SolverConfig = field(default_factory=lambda: RecedingHorizon().solver)

    @property
    def key(self) -> str:
        k = f"{self.scenario}|{self.method}|{self.delay.delay_prob}|{self.delay.max_delay}|{self.delay.seed}|{self.backend}|{self.solver.backend}"
        k = k if self.margin is None else f"{k}|margin={self.margin}"
        return k if self.zenoh is None else f"{k}|zenoh"

    @property
    def computation_key(self) -> str:
        """As `Trial.computation_key`: with nothing delayed or dropped every message is fresh,
        d_max is 0 and DA, LB and FP use rho_base everywhere; under the `full` global update
        (the MPC default) their runs are bit-identical, so one run serves all three rows.
        Over sockets every run has its own timing: never merged."""
        if self.zenoh is not None or self.delay.delay_prob > 0 or self.delay.drop_prob > 0 or self.method not in ("da", "lb", "fp"):
            return self.key
        k = f"{self.scenario}|da|lb|fp|0|-|{self.delay.seed}|{self.backend}|{self.solver.backend}"
        return k if self.margin is None else f"{k}|margin={self.margin}"


def run_mpc_trial(t: MPCTrial) -> dict:
    mpc = RecedingHorizon(scenario=t.scenario, method=t.method, delay=t.delay, backend=t.backend, margin=t.margin, solver=t.solver)
    s = run_mpc(mpc).summary if t.zenoh is None else up_trial_summary(t.key, t.zenoh, mpc=mpc)
    tm = s["timings"]
    return {
        "key": t.key, "scenario": t.scenario, "method": t.method, "delay_prob": t.delay.delay_prob,
        "max_delay": t.delay.max_delay, "seed": t.delay.seed, "success": int(s["success"]), "collisions": s["collisions"],
        "min_separation": s["min_separation"], "makespan_s": s["makespan_s"], "sim_time_s": s["sim_time_s"],
        "fallbacks": s["fallbacks"], "solver_failures": s["solver_failures"], "deliveries": s.get("deliveries"),
        "deadlocks": s.get("deadlocks"), "mean_primal": s["mean_primal_residual"], "mean_dual": s["mean_dual_residual"],
        "staleness_mean": (s.get("staleness") or {}).get("mean"), "solve_ms_median": tm["solve_ms_median"],
        "mpc_step_ms_mean": tm["mpc_step_ms_mean"], "wall_s": tm["wall_s"], "solver": t.solver.backend,
    }


def _num(v: str):
    if v in ("", "None", "nan"):
        return np.nan
    try:
        return json.loads(v)
    except ValueError:
        return v


def read_mpc_rows(path: Path) -> list[dict]:
    with Path(path).open() as f:
        return [{k: (_num(v) if k not in ("key", "scenario", "method", "solver") else v) for k, v in r.items()} for r in csv.DictReader(f)]
