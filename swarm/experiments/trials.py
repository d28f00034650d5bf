"""One trial type for every experiment: a schedule (one-shot or receding horizon) to run, in-process
or as a `swarm up` tree, and the row of trials.csv it gives.

Keys name everything that makes a trial (and stay as the published trials.csv files have them,
so a sweep resumes by key); trials with equal computation keys compute bit-identical results
and share one run.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm.experiments.zenoh_trials import ZenohOptions, up_trial_summary
from swarm.run.inproc import run_mpc, run_plan
from swarm.run.spec import OneShot, RecedingHorizon

__all__ = ["ONE_SHOT_FIELDS", "RECEDING_FIELDS", "Trial", "read_rows", "run_trial", "widen_header"]

ONE_SHOT_FIELDS = [
    "key", "tag", "method", "global_update", "delay_prob", "max_delay", "seed", "success", "collisions",
    "min_separation", "max_goal_error", "cost", "final_primal", "final_dual", "final_primal_owner",
    "final_disagreement", "solver_failures", "staleness_mean", "solve_ms_median", "wall_s", "solver",
]
RECEDING_FIELDS = [
    "key", "scenario", "method", "delay_prob", "max_delay", "seed", "success", "collisions", "min_separation",
    "makespan_s", "sim_time_s", "fallbacks", "solver_failures", "deliveries", "deadlocks", "mean_primal", "mean_dual",
    "staleness_mean", "solve_ms_median", "mpc_step_ms_mean", "wall_s", "solver",
    "safety", "interventions", "safety_brakes", "safety_deadlocks", "safety_ms_p99", "rho_base", "cost_scale",
]
_TEXT = {"key", "tag", "method", "global_update", "scenario", "solver", "safety"}


@dataclass(frozen=True)
class Trial:
    schedule: OneShot | RecedingHorizon
    tag: str = "shared"  # one-shot trials: names the shared configuration (e.g. a sweep point)
    zenoh: ZenohOptions | None = None  # None: the in-process engine; else a `swarm up` tree per trial

    @property
    def receding(self) -> bool:
        return isinstance(self.schedule, RecedingHorizon)

    @property
    def method(self) -> str:
        """The method as rows and reports name it (`fc-hard`: FC-Opt with hard collision rows)."""
        return self.schedule.label if self.receding else self.schedule.method

    @property
    def delay(self):
        return self.schedule.delay

    @property
    def own(self) -> dict:
        """The columns of its row that are this trial's own when a shared run's row stands for it."""
        d = self.delay
        out = {"key": self.key, "method": self.method, "delay_prob": d.delay_prob, "max_delay": d.max_delay}
        if self.receding:
            out.update(rho_base=self.schedule.rho_x, cost_scale=self.schedule.cost_scale)
        return out

    @property
    def fields(self) -> list[str]:
        return RECEDING_FIELDS if self.receding else ONE_SHOT_FIELDS

    @property
    def key(self) -> str:
        return self._key()

    def _key(self, rho: bool = True) -> str:
        """The trial's key; `rho=False`: without its rho_base (for a method that has no penalty)."""
        s, d = self.schedule, self.delay
        if self.receding:
            k = f"{s.scenario}|{s.method}|{d.delay_prob}|{d.max_delay}|{d.seed}|{s.backend}|{s.solver.backend}"
            k = k if s.margin is None else f"{k}|margin={s.margin}"
            k = f"{k}|safety" if s.safety.enabled else k  # keys of filter-off trials stay as published
            k += _variant(s, rho)
        else:
            k = f"{self.tag}|{s.admm.method}|{s.admm.global_update}|{d.delay_prob}|{d.max_delay}|{d.seed}|{s.admm.solver.backend}"
        return k if self.zenoh is None else f"{k}|zenoh"

    @property
    def computation_key(self) -> str:
        """Trials with equal computation keys compute bit-identical results (one run serves all).

        With nothing delayed or dropped every message is fresh (staleness 0), so max_delay plays
        no part, d_max is 0 and DA, LB and FP all use rho_base everywhere; under the `full` global
        update their arithmetic is then the same operation for operation
        (tests/swarm/experiments/test_runner.py checks it). `avg` is not merged: DA's weighted
        average equals LB/FP's plain one only up to rounding. The centralised reference never sees
        the delay model. Over sockets every run has its own timing: never merged."""
        s, d = self.schedule, self.delay
        if self.zenoh is not None:
            return self.key
        same = zero_delay_class(s.method)
        if self.receding:
            if s.method == "fc":  # FC-Opt has no consensus, so no penalty: rho_base plays no part
                return self._key(rho=False)
            if d.delay_prob > 0 or d.drop_prob > 0 or same is None:
                return self.key
            k = f"{s.scenario}|{same}|0|-|{d.seed}|{s.backend}|{s.solver.backend}"
            k = k if s.margin is None else f"{k}|margin={s.margin}"
            return (f"{k}|safety" if s.safety.enabled else k) + _variant(s)
        a, solver = s.admm, s.admm.solver.backend
        if a.method == "central":
            return f"{self.tag}|central|{a.global_update}|-|-|{d.seed}|{solver}"
        if d.delay_prob > 0 or d.drop_prob > 0:
            return self.key
        method = same if same is not None and a.global_update == "full" else a.method
        return f"{self.tag}|{method}|{a.global_update}|0|-|{d.seed}|{solver}"


_REF = RecedingHorizon()


def _variant(s: RecedingHorizon, rho: bool = True) -> str:
    """The key's suffix for what a sensitivity trial moves off the shared values (ρ_base, the cost
    scale) and for FC-Opt's hard rows; empty for every published trial, whose keys stay as they are."""
    out = f"|rho_base={s.rho_x:g}" if rho and s.rho_x != _REF.rho_x else ""
    out += f"|cost_scale={s.cost_scale:g}" if s.cost_scale != _REF.cost_scale else ""
    return out + ("|hard" if s.method == "fc" and s.soft_collisions is None else "")


def zero_delay_class(method: str) -> str | None:
    """The methods whose arithmetic equals `method`'s when every message is fresh (d = 0, d_max = 0):
    those registered as the same as DA at zero delay (LB and FP: rho_base everywhere), with DA,
    spelled "da|lb|fp"; None for a method that is its own (RB, FC-Opt, a plug-in unless it says)."""
    from swarm.core import registry

    if method not in registry.names("policy"):
        return None
    same = {m for m in registry.names("policy") if registry.entry("policy", m).meta.get("same_as_at_zero_delay") == "da"} | {"da"}
    return "|".join(m for m in registry.names("policy") if m in same) if method in same else None


def run_trial(t: Trial) -> dict:
    """Run one trial; its row of trials.csv."""
    s, d = t.schedule, t.delay
    summary = (run_mpc(s) if t.receding else run_plan(s)).summary if t.zenoh is None else up_trial_summary(t.key, t.zenoh, s)
    tm = summary["timings"]
    if t.receding:
        sf = summary.get("safety") or {}
        return {
            "key": t.key, "scenario": s.scenario, "method": t.method, "delay_prob": d.delay_prob, "max_delay": d.max_delay, "seed": d.seed,
            "success": int(summary["success"]), "collisions": summary["collisions"], "min_separation": summary["min_separation"],
            "makespan_s": summary["makespan_s"], "sim_time_s": summary["sim_time_s"], "fallbacks": summary["fallbacks"],
            "solver_failures": summary["solver_failures"], "deliveries": summary.get("deliveries"), "deadlocks": summary.get("deadlocks"),
            "mean_primal": summary["mean_primal_residual"], "mean_dual": summary["mean_dual_residual"],
            "staleness_mean": (summary.get("staleness") or {}).get("mean"), "solve_ms_median": tm["solve_ms_median"],
            "mpc_step_ms_mean": tm["mpc_step_ms_mean"], "wall_s": tm["wall_s"], "solver": s.solver.backend,
            "safety": "on" if s.safety.enabled else "off", "interventions": sf.get("interventions", 0), "safety_brakes": sf.get("brakes", 0),
            "safety_deadlocks": sf.get("deadlocks", 0), "safety_ms_p99": sf.get("ms_p99"),
            "rho_base": s.rho_x, "cost_scale": s.cost_scale,
        }
    last = lambda v: v[-1] if v else float("nan")
    return {
        "key": t.key, "tag": t.tag, "method": s.admm.method, "global_update": s.admm.global_update, "delay_prob": d.delay_prob,
        "max_delay": d.max_delay, "seed": d.seed, "success": int(summary["success"]), "collisions": summary["collisions"],
        "min_separation": summary["min_separation"], "max_goal_error": max(summary["goal_errors"]), "cost": summary["cost"],
        "final_primal": last(summary["primal_residual"]), "final_dual": last(summary["dual_residual"]),
        # the deployed summary has no owner-residual / disagreement series (agents do not share them)
        "final_primal_owner": last(summary.get("primal_residual_owner", [])), "final_disagreement": last(summary.get("disagreement", [])),
        "solver_failures": summary["solver_failures"], "staleness_mean": summary["staleness"]["mean"],
        "solve_ms_median": tm["solve_ms_median"], "wall_s": tm["wall_s"], "solver": s.admm.solver.backend,
    }


def _num(v: str):
    if v in ("", "None", "nan"):
        return np.nan
    try:
        return json.loads(v)
    except ValueError:
        return v


def widen_header(path: Path, fields: list[str]) -> bool:
    """Rewrite a trials.csv whose header lacks some of `fields` (a file from before a column
    was added) with the full header, old rows keeping their values and empty new columns, so a
    sweep can resume into it. Returns whether the file was rewritten."""
    with Path(path).open(newline="") as f:
        r = csv.DictReader(f)
        head = list(r.fieldnames or [])
        if not head or set(fields) <= set(head):
            return False
        rows = list(r)
    extra = [h for h in head if h not in fields]
    if extra:
        raise ValueError(f"{path}: columns {extra} are not trials.csv columns of this experiment")
    tmp = Path(path).with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)
    return True


def read_rows(path: Path) -> list[dict]:
    """The rows of a trials.csv, numbers as numbers (nan where empty), text columns as text."""
    with Path(path).open() as f:
        return [{k: (v if k in _TEXT else _num(v)) for k, v in r.items()} for r in csv.DictReader(f)]
