"""One view of a run for its pictures, whichever the schedule and wherever it comes from.

A `RunView` holds what the figures and the animation draw: the robots' states over time, their
goals at each moment, the planned horizons (receding horizon), the scenery, and, when it was built
from a recording, the agents' per-iteration metrics. `RunView.of_log(log)` reads a deployed run's
recording (a one-shot run draws its final plans, a receding-horizon run the sim's states and the
agents' commands); `RunView.of_result(result)` an in-process receding-horizon run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.scenarios.trajopt import circle_swap
from swarm.core.errors import RecordingError
from swarm.recorder.iteration import solve_values
from swarm.recorder.log import RunLog

__all__ = ["RunView", "method_name"]


def method_name(method: str) -> str:
    return "FC-Opt" if method == "fc" else f"{method.upper()}-ADMM"


@dataclass
class RunView:
    receding: bool
    n: int
    t: np.ndarray  # (S,) time of each frame [s]
    x: np.ndarray  # (N, S, nx) state of each robot at each frame
    pos: list[int]  # position indices of the state
    goals: np.ndarray  # (S, N, len(pos)) each robot's goal position at each frame
    r_min: float
    margin: float
    dt: float  # knot spacing (one-shot) or control period (receding horizon) [s]
    model: str  # the model's registered name
    scenario: str
    header: str  # what every title says about the run, under its subject
    source: str  # where the positions come from, for legends
    plans: np.ndarray | None = None  # (S, N, K+1, len(pos)) the horizon each robot commanded (nan: none)
    boxes: tuple = ()
    steps: np.ndarray | None = None  # (S,) control step of each frame
    reached: np.ndarray | None = None  # (S,) robots at their goal (deliveries in the warehouse)
    fallbacks_cum: np.ndarray | None = None  # (S,) fallbacks applied so far
    cmd_ok: np.ndarray | None = None  # (S, N) a command with ok = true recorded for the step
    cmd_bad: np.ndarray | None = None  # (S, N) a command with ok = false recorded for the step
    safety_delta: np.ndarray | None = None  # (S, N) how much the safety filter changed the command (nan: not filtered)
    safety_brake: np.ndarray | None = None  # (S, N) the filter braked (its QP had no solution)
    log: RunLog | None = None
    heading_idx: int | None = None  # the state index of the robots' heading (the model's), None: none
    counts: str = "reached"  # what `reached` counts (the task logic's: "reached", the warehouse's "delivered")

    # ---- constructors ---------------------------------------------------------------------------
    @classmethod
    def of_log(cls, log: RunLog) -> RunView:
        return _receding_of_log(log) if log.receding else _one_shot_of_log(log)

    @classmethod
    def of_result(cls, res) -> RunView:
        """An in-process receding-horizon run (`swarm.run.inproc.MPCResult`)."""
        sc, s = res.scenario, res.summary
        pos = list(sc.model.pos_idx)
        S = res.x.shape[1]
        goals = np.asarray(res.goals)[:, :, pos]
        goals = np.concatenate([goals, goals[-1:]]) if len(goals) == S - 1 else goals
        plans = np.asarray(res.plans)
        plans = np.concatenate([plans, np.full_like(plans[-1:], np.nan)]) if len(plans) == S - 1 else plans
        d = s["config"]["mpc"]["delay"]
        verdict = f"{'success' if s['success'] else 'failure'}" + (f", makespan {s['makespan_s']:.2f} s" if s.get("makespan_s") else "")
        header = f"{sc.name} MPC, {method_name(s['method'])}, N={sc.n}, P_delay={d['delay_prob']:g}, d_max={d['max_delay']}, seed={s['seed']}: {verdict}"
        dt = float(sc.model.dt)
        return cls(True, sc.n, np.arange(S) * dt, np.asarray(res.x), pos, goals, float(sc.r_min), float(sc.margin), dt, sc.model.name, sc.name,
                   header, "executed", plans=plans[..., : len(pos)], boxes=tuple(sc.boxes), steps=np.arange(S),
                   heading_idx=sc.model.heading_idx, counts=sc.task_logic().counts)

    # ---- what the pictures draw -------------------------------------------------------------------
    @property
    def p(self) -> np.ndarray:
        """(N, S, len(pos)) positions."""
        return self.x[..., self.pos]

    @property
    def progress_label(self) -> str:
        """What the task's progress count counts, as a plot names it."""
        return "robots at their goal" if self.counts == "reached" else f"{self.counts} so far"

    @property
    def is_3d(self) -> bool:
        return len(self.pos) == 3

    @property
    def heading(self) -> np.ndarray | None:
        return self.x[..., self.heading_idx] if self.heading_idx is not None else None

    def title(self, what: str) -> str:
        return f"{what}\n{self.header}"

    def separations(self) -> tuple[np.ndarray, np.ndarray]:
        """(S,) smallest distance between any two robots at each frame, (N, S) each robot's nearest."""
        d = np.linalg.norm(self.p[:, None] - self.p[None, :], axis=-1)
        d[np.arange(self.n), np.arange(self.n)] = np.inf
        return d.min(axis=(0, 1)), d.min(axis=1)

    def status(self, k: int, dmin: float) -> str:
        """The text under frame k of an animation."""
        close = " < r_min!" if dmin < self.r_min else ""
        step = f"step {self.steps[k]:>3}  " if self.steps is not None else ""
        s = f"{step}t = {self.t[k]:5.2f} s  closest pair {dmin:.3f} m{close}"
        if self.reached is not None:
            s += f"\n{'at goal' if self.counts == 'reached' else self.counts} {self.reached[k]}  fallbacks so far {self.fallbacks_cum[k]}"
        if self.is_3d:
            s += f"\naltitude {self.p[:, k, 2].min():.2f}..{self.p[:, k, 2].max():.2f} m"
        return s

    # ---- the agents' per-iteration metrics (from a recording) ---------------------------------------
    def _log(self) -> RunLog:
        if self.log is None:
            raise RecordingError("this view was not read from a recording: it holds no per-iteration metrics")
        return self.log

    @property
    def iters_per_step(self) -> int:
        return int(self._log().schedule.iters_per_step) if self.receding else 0

    def staleness(self) -> tuple[list[int], list[int]]:
        ps = [p for m in self._log().metrics.values() for p in m.values()]
        return [v for p in ps for v in p.stale_gl], [v for p in ps for v in p.stale_lg]

    def solve_ms(self) -> list[float]:
        return solve_values(p for m in self._log().metrics.values() for p in m.values())

    def residuals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Iterations, 2-norm over agents of primal / dual at each iteration, per agent (N, T) (nan: missing)."""
        log = self._log()
        T = sorted({t for m in log.metrics.values() for t in m})
        pa = np.full((self.n, len(T)), np.nan)
        da = np.full((self.n, len(T)), np.nan)
        col = {t: k for k, t in enumerate(T)}
        for i, m in log.metrics.items():
            if 0 <= i < self.n:
                for t, p in m.items():
                    pa[i, col[t]], da[i, col[t]] = p.primal, p.dual
        return np.array(T, dtype=int), np.sqrt(np.nansum(pa**2, axis=0)), np.sqrt(np.nansum(da**2, axis=0)), pa, da

    def rho_links(self) -> dict[tuple[int, int], tuple[list[int], list[float]]]:
        """ρ^i_j by iteration for every link i -> j (j != i): ρ is over i's neighbourhood, itself first."""
        out: dict[tuple[int, int], tuple[list[int], list[float]]] = {}
        for i, m in sorted(self._log().links.items()):
            for t, (src, rho) in sorted(m.items()):
                for j, r in zip([i] + list(src), rho):
                    if j != i:
                        ts, rs = out.setdefault((i, j), ([], []))
                        ts.append(t)
                        rs.append(r)
        return out

    def solve_ms_per_step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Steps with solves, and the median and max solve time of each step (all agents, all its iterations)."""
        by: dict[int, list[float]] = {}
        I = self.iters_per_step
        for m in self._log().metrics.values():
            for t, p in m.items():
                by.setdefault(t // I, []).extend(p.solve_ms)
        s = np.array(sorted(k for k, v in by.items() if v))
        return s, np.array([np.median(by[k]) for k in s]), np.array([np.max(by[k]) for k in s])

    def fallbacks_per_step(self) -> np.ndarray:
        """Fallbacks applied at each step (from the cumulative count on the states)."""
        f = self.fallbacks_cum
        return np.diff(f, prepend=f[0] if self.steps[0] > 0 else 0)


def _one_shot_of_log(log: RunLog) -> RunView:
    """Trajectory optimisation: the plans are what executes; one frame per knot."""
    plan = log.schedule
    problem = circle_swap(plan.scenario, seed=plan.seed)
    m = problem.model
    pos = list(m.pos_idx)
    xs = {i: log.finals[i]["x"] for i in log.finals} or log.plans
    if len(xs) < log.n:
        xs = {**log.plans, **xs}
    if len(xs) < log.n:
        raise RecordingError(f"plans of {len(xs)}/{log.n} agents in the chosen window: nothing to draw for the others (widen --from/--to)")
    source = "final plans" if len(log.finals) == log.n else "latest plans"
    x = np.stack([xs[i] for i in sorted(xs)])
    S = x.shape[1]
    goals = np.broadcast_to(np.asarray(problem.goals)[:, pos], (S, log.n, len(pos)))
    d = plan.delay
    header = f"{method_name(plan.admm.method)}, N={log.n}, P_delay={d.delay_prob:g}, d_max={d.max_delay}, seed={d.seed}  (run {log.run})"
    dt = float(m.dt)
    return RunView(False, log.n, np.arange(S) * dt, x, pos, goals, float(problem.r_min), 0.0, dt, m.name, "circle", header, source, log=log,
                   heading_idx=m.heading_idx)


def _receding_of_log(log: RunLog) -> RunView:
    """Receding horizon: robots from the sim's `sim/state` stream (what was executed and observed),
    goals from the same states (they change in the warehouse), planned horizons from the `cmd`s."""
    sc = log.scenario
    pos = list(sc.model.pos_idx)
    by_step: dict[int, dict] = {}  # one state per step (the newest if a step was published twice)
    for _, p in log.states:
        by_step[int(p.get("step", len(by_step)))] = p
    if not by_step:
        if log.record != "all":
            raise RecordingError(f"a --record {log.record} recording keeps no sim/state: an MPC run's figures and animation need --record all")
        raise RecordingError("no sim/state message in the chosen window: nothing to draw (widen --from/--to)")
    steps = np.array(sorted(by_step))
    st = [by_step[s] for s in steps]
    x = np.stack([p["x"] for p in st], axis=1)
    init = np.asarray(sc.goals)
    goals = np.stack([p["goals"] if "goals" in p and p["goals"].shape == init.shape else init for p in st])[..., pos]
    K1, S = sc.K + 1, len(steps)
    plans = np.full((S, log.n, K1, len(pos)), np.nan)
    ok = np.zeros((S, log.n), dtype=bool)
    bad = np.zeros((S, log.n), dtype=bool)
    sdelta = np.full((S, log.n), np.nan)
    sbrake = np.zeros((S, log.n), dtype=bool)
    col = {int(s): k for k, s in enumerate(steps)}
    for _, i, c in log.cmds:
        k = col.get(int(c.get("step", -1)))
        if k is None:
            continue
        if "x" in c and c["x"].shape == (K1, sc.model.nx):
            plans[k, i] = c["x"][:, pos]
        good = bool(c.get("ok", True))
        if c.get("safety") in ("pass", "filter", "brake"):
            sdelta[k, i] = float(c.get("safety_delta", 0.0))
            sbrake[k, i] = c["safety"] == "brake"
        ok[k, i] |= good
        bad[k, i] |= not good
    d = log.schedule.delay
    verdict = ""
    if log.sim_final is not None:
        mm = log.sim_final["metrics"]
        ms = mm.get("makespan_s")
        verdict = f": {'success' if mm.get('success') else 'failure'} ({mm.get('end', '')}" + (f", makespan {ms:.2f} s)" if ms else ")")
    header = f"{sc.name} MPC, {method_name(log.schedule.method)}, N={log.n}, P_delay={d.delay_prob:g}, d_max={d.max_delay}, seed={d.seed}{verdict}\nrun {log.run}"
    return RunView(True, log.n, np.array([p["t"] for p in st]), x, pos, goals, float(sc.r_min), float(sc.margin), float(sc.model.dt), sc.model.name, sc.name,
                   header, "sim/state", plans=plans, boxes=tuple(sc.boxes), steps=steps, reached=np.array([p.get("reached", 0) for p in st]),
                   fallbacks_cum=np.array([p.get("fallbacks", 0) for p in st]), cmd_ok=ok, cmd_bad=bad,
                   safety_delta=sdelta, safety_brake=sbrake, log=log, heading_idx=sc.model.heading_idx, counts=sc.task_logic().counts)
