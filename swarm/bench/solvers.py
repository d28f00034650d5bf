"""Captured local QPs, replayed through every solver backend: the same problems, one run.

`capture_solves()` records every local QP an in-process run hands to its backends (the
data of each solve, and every primal warm start), one sequence per LocalQP in the order
the QPs were built (agent id). `replay()` feeds the same sequences to fresh backends of
each configuration, interleaved event by event in a shuffled order, and times each solve
(wall and CPU). A `Capture` saves to and loads from one compressed .npz file.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from agent import local_qp
from agent.qp_solvers import QPBackend, QPData, QPStructure, SolverConfig, make_solver, with_backend
from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from swarm.run.inproc import run_mpc, run_plan
from swarm.run.shared import SHARED
from swarm.run.spec import OneShot, RecedingHorizon

__all__ = ["FAMILIES", "Capture", "Sequence", "capture_mpc", "capture_solves", "capture_trajopt", "objective", "replay", "violation"]


@dataclass
class Sequence:
    """What one LocalQP's backend was asked, in order: ("solve", QPData) and ("warm", x)."""

    structure: QPStructure
    events: list[tuple[str, object]] = field(default_factory=list)

    def solves(self) -> list[QPData]:
        return [e for kind, e in self.events if kind == "solve"]

    def window(self, start: int, stop: int) -> Sequence:
        """The solves start..stop-1 (and the warm starts between them), primed by solve start-1:
        a backend replaying it first solves the priming problem, untimed."""
        idx = [k for k, (kind, _) in enumerate(self.events) if kind == "solve"]
        first = idx[max(start - 1, 0)]
        last = idx[stop - 1] if stop - 1 < len(idx) else len(self.events) - 1
        ev = self.events[first : last + 1]
        return Sequence(self.structure, [("prime", ev[0][1])] + ev[1:] if start > 0 else ev)


class _Recording:
    """A backend that logs what it is asked, then delegates."""

    def __init__(self, inner: QPBackend, seq: Sequence) -> None:
        self.inner, self.seq = inner, seq
        self.name = inner.name

    @property
    def is_set_up(self) -> bool:
        return self.inner.is_set_up

    def solve(self, data: QPData, time_limit_s):
        d = QPData(data.p_diag.copy(), data.q.copy(), data.a_vals.copy(), data.l.copy(), data.u.copy(), data.p_changed, data.a_changed)
        self.seq.events.append(("solve", d))
        return self.inner.solve(data, time_limit_s)

    def warm_start(self, x: np.ndarray) -> None:
        self.seq.events.append(("warm", x.copy()))
        self.inner.warm_start(x)


@contextlib.contextmanager
def capture_solves():
    """Record the QPs of every LocalQP built inside the block; yields the list of sequences."""
    seqs: list[Sequence] = []
    make = local_qp.make_solver

    def recording(st: QPStructure, cfg: SolverConfig):
        seq = Sequence(st)
        seqs.append(seq)
        return _Recording(make(st, cfg), seq)

    local_qp.make_solver = recording
    try:
        yield seqs
    finally:
        local_qp.make_solver = make


def objective(d: QPData, v: np.ndarray) -> float:
    return float(0.5 * np.dot(d.p_diag * v, v) + np.dot(d.q, v))


def violation(st: QPStructure, d: QPData, v: np.ndarray) -> float:
    av = np.bincount(st.a_rows, weights=d.a_vals * v[st.a_cols], minlength=st.n_rows)
    return float(max(np.max(np.maximum(d.l - av, 0.0), initial=0.0), np.max(np.maximum(av - d.u, 0.0), initial=0.0)))


@dataclass
class Capture:
    """Sequences of one problem family (e.g. mpc, trajopt), and how they were made."""

    family: str
    source: str
    sequences: list[Sequence]

    def save(self, path: Path) -> None:
        arrays: dict[str, np.ndarray] = {"family": np.array(self.family), "source": np.array(self.source)}
        for s, seq in enumerate(self.sequences):
            st = seq.structure
            for name in ("a_rows", "a_cols", "row_kind", "var_stage"):
                arrays[f"s{s}_{name}"] = getattr(st, name).astype(np.int32)
            arrays[f"s{s}_size"] = np.array([st.n, st.n_rows])
            kinds = []
            for e, (kind, obj) in enumerate(seq.events):
                kinds.append(kind)
                if kind == "warm":
                    arrays[f"s{s}_e{e}_x"] = obj
                else:
                    for name in ("p_diag", "q", "a_vals", "l", "u"):
                        arrays[f"s{s}_e{e}_{name}"] = getattr(obj, name)
                    arrays[f"s{s}_e{e}_flags"] = np.array([obj.p_changed, obj.a_changed])
            arrays[f"s{s}_kinds"] = np.array(kinds)
        np.savez_compressed(path, n_seq=np.array(len(self.sequences)), **arrays)

    @classmethod
    def load(cls, path: Path) -> Capture:
        z = np.load(path)
        seqs = []
        for s in range(int(z["n_seq"])):
            n, n_rows = (int(v) for v in z[f"s{s}_size"])
            st = QPStructure(n, n_rows, *(z[f"s{s}_{name}"].astype(np.int64) for name in ("a_rows", "a_cols", "row_kind", "var_stage")))
            ev: list[tuple[str, object]] = []
            for e, kind in enumerate(str(k) for k in z[f"s{s}_kinds"]):
                if kind == "warm":
                    ev.append((kind, z[f"s{s}_e{e}_x"]))
                else:
                    p, a = (bool(v) for v in z[f"s{s}_e{e}_flags"])
                    ev.append((kind, QPData(*(z[f"s{s}_e{e}_{name}"] for name in ("p_diag", "q", "a_vals", "l", "u")), p, a)))
            seqs.append(Sequence(st, ev))
        return cls(str(z["family"]), str(z["source"]), seqs)


@dataclass
class Timed:
    wall_ms: list[float] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    objective: list[float] = field(default_factory=list)
    violation: list[float] = field(default_factory=list)
    failed: int = 0
    fallbacks: int = 0


def replay(sequences: list[Sequence], configs: dict[str, SolverConfig], seed: int = 0, keep_solutions: bool = False) -> dict[str, Timed]:
    """Every sequence through a fresh backend of every configuration, interleaved event by event
    (the order of the configurations shuffled per event); a "prime" event is solved untimed."""
    rng = np.random.default_rng(seed)
    out = {name: Timed() for name in configs}
    names = list(configs)
    for seq in sequences:
        backends = {name: make_solver(seq.structure, cfg) for name, cfg in configs.items()}
        for kind, obj in seq.events:
            for name in rng.permutation(names):
                b, t = backends[name], out[name]
                if kind == "warm":
                    if b.is_set_up:
                        b.warm_start(obj)
                    continue
                w0, c0 = time.perf_counter(), time.process_time()
                sol = b.solve(obj, None)
                w1, c1 = time.perf_counter(), time.process_time()
                if kind == "prime":
                    continue
                t.wall_ms.append(1e3 * (w1 - w0))
                t.cpu_ms.append(1e3 * (c1 - c0))
                t.iterations.append(sol.iterations)
                t.fallbacks += int(sol.fallback)
                if sol.x is None:
                    t.failed += 1
                    t.objective.append(np.nan)
                    t.violation.append(np.nan)
                else:
                    t.objective.append(objective(obj, sol.x))
                    t.violation.append(violation(seq.structure, obj, sol.x))
    return out


def _stats(v) -> dict:
    v = np.asarray(v, dtype=float)
    if v.size == 0:
        return {"median": None, "p95": None, "mean": None, "n": 0}
    return {"median": round(float(np.median(v)), 3), "p95": round(float(np.percentile(v, 95)), 3), "mean": round(float(np.mean(v)), 3), "n": int(v.size)}


def summarise(t: Timed) -> dict:
    return {
        "cpu_ms": _stats(t.cpu_ms),
        "wall_ms": _stats(t.wall_ms),
        "iterations": _stats(t.iterations),
        "failed": t.failed,
        "fallbacks": t.fallbacks,
    }


# ---- the captures of the bench -----------------------------------------------------------------
FAMILIES = ("mpc", "trajopt", "drones")


def capture_mpc(scenario: str = "circle", n_agents: int | None = 8, windows=((10, 12), (25, 27), (40, 42)), delay_prob: float = 0.4, seed: int = 0) -> Capture:
    """Every local QP of control steps in `windows` (ranges of steps) of one in-process MPC run
    (DA, P_delay, d_max 2, kinematic backend, OSQP as the run's solver), each window primed."""

    cfg = RecedingHorizon(scenario=scenario, n_agents=n_agents, method="da", delay=DelayConfig(delay_prob, 2, 0.0, seed), backend="kinematic",
                    solver=family_solver("mpc", "osqp"), safety=SafetyConfig())
    last = max(b for _, b in windows)
    cfg = replace(cfg, time_limit=last * 0.075 + 1e-6)
    with capture_solves() as seqs:
        run_mpc(cfg)
    per_step = cfg.admm_iters * cfg.sqp_steps
    out = [seq.window(a * per_step, b * per_step) for seq in seqs for a, b in windows if len(seq.solves()) >= b * per_step]
    src = f"run_mpc {scenario} N={n_agents} da P_delay={delay_prob} d_max=2 seed={seed} kinematic; steps {list(windows)}"
    return Capture(scenario if scenario != "circle" else "mpc", src, out)


def capture_trajopt(agents=(0, 1), delay_prob: float = 0.0, seed: int = 0) -> Capture:
    """Every local QP of agents `agents` in one in-process `swarm plan` run (N=8, DA, shared
    configuration, 30 iterations x 5 SQP steps, OSQP as the run's solver)."""

    d = DelayConfig(delay_prob, 2 if delay_prob > 0 else 0, 0.0, seed)
    cfg = OneShot(scenario=SHARED.scenario, admm=replace(SHARED.admm, d_max=d.d_max, solver=family_solver("trajopt", "osqp")), delay=d)
    with capture_solves() as seqs:
        run_plan(cfg)
    return Capture("trajopt", f"run_plan circle swap N=8 da P_delay={delay_prob} seed={seed}; agents {list(agents)}", [seqs[i] for i in agents])


def family_solver(family: str, backend: str) -> SolverConfig:
    """The solver settings a run of this family uses, with `backend` as its backend."""

    return with_backend(SHARED.admm.solver if family == "trajopt" else RecedingHorizon().solver, backend)


def family_captures(quick: bool = False) -> dict[str, Capture]:
    """The bench's captured problems, regenerated (the runs are deterministic)."""
    mpc_windows = ((10, 11), (25, 26)) if quick else ((10, 12), (25, 27), (40, 42))
    drone_windows = ((3, 4),) if quick else ((3, 5), (8, 10))
    return {
        "mpc": capture_mpc("circle", 8, mpc_windows),
        "trajopt": capture_trajopt((0,) if quick else (0, 1)),
        "drones": capture_mpc("drones", None, drone_windows),
    }


def local_solve_ms_by_solver(captures: dict[str, Capture], solvers=("osqp", "piqp", "hybrid")) -> dict:
    """Per backend and family: CPU ms per local solve (median, p95, mean), all backends on the
    same captured problems in one interleaved replay; iterations, failures and fallbacks beside."""
    out: dict = {b: {} for b in solvers}
    for fam, cap in captures.items():
        res = replay(cap.sequences, {b: family_solver(fam, b) for b in solvers})
        for b in solvers:
            s = summarise(res[b])
            out[b][fam] = {**s["cpu_ms"], "wall_ms": s["wall_ms"], "iterations": s["iterations"], "failed": s["failed"], "fallbacks": s["fallbacks"]}
    return out


def mpc_step_ms_by_solver(solvers=("osqp", "piqp", "hybrid"), steps: int = 12, repeats: int = 2) -> dict:
    """Per backend: wall ms of one control step (8 agents x 10 ADMM iterations, in-process,
    circle, DA, P_delay 0.4, kinematic backend) over the first `steps` steps; the backends'
    runs alternate, `repeats` times each."""

    walls: dict[str, list[float]] = {b: [] for b in solvers}
    for _ in range(repeats):
        for b in solvers:
            cfg = RecedingHorizon(scenario="circle", n_agents=8, method="da", delay=DelayConfig(0.4, 2, 0.0, 0), backend="kinematic",
                            time_limit=steps * 0.075 - 1e-6, solver=family_solver("mpc", b), safety=SafetyConfig())
            r = run_mpc(cfg)
            walls[b] += r.summary["timings"]["mpc_step_ms"]
    return {b: _stats(v) for b, v in walls.items()}
