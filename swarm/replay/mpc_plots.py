"""Figures and the animation of one receding-horizon (MPC) run, from its recording alone.

Robots come from the sim's `sim/state` stream (what was executed and observed), goals from the
same states (they change in the warehouse), planned horizons from the agents' `cmd`s, and the
ADMM numbers from the agents' per-iteration `metrics`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.render import top_down_axes
from swarm.core.errors import RecordingError
from swarm.recorder.log import RunLog
from swarm.replay.plots import (
    MetricsView,
    _agent_colors,
    figure_writer,
    separation_lines,
    solve_time_hist,
    staleness_hist,
)

__all__ = ["MpcView", "write_mpc_plots", "render_mpc_gif", "MPC_PLOTS"]

MPC_PLOTS = ("trajectories", "separation", "residuals", "staleness", "solve_time", "fallbacks")


class MpcView(MetricsView):
    """Arrays the MPC figures need: states, goals and plans per step, metrics per iteration and per step."""

    def __init__(self, log: RunLog) -> None:
        self.log = log
        sc = self.sc = log.scenario
        self.n = log.n
        self.pos = list(sc.model.pos_idx)
        self.dt = float(sc.model.dt)
        self.r_min = float(sc.r_min)
        self.margin = float(sc.margin)
        self.I = log.schedule.iters_per_step
        # one state per step (the newest if a step was published twice)
        by_step: dict[int, dict] = {}
        for _, p in log.states:
            by_step[int(p.get("step", len(by_step)))] = p
        if not by_step:
            raise RecordingError("no sim/state message in the chosen window: nothing to draw (widen --from/--to)")
        self.steps = np.array(sorted(by_step))
        st = [by_step[s] for s in self.steps]
        self.t = np.array([p["t"] for p in st])
        self.x = np.stack([p["x"] for p in st], axis=1)  # (N, S, nx)
        self.p = self.x[..., self.pos]
        init = np.asarray(sc.goals)
        self.goals = np.stack([p["goals"] if "goals" in p and p["goals"].shape == init.shape else init for p in st])  # (S, N, nx)
        self.fallbacks_cum = np.array([p.get("fallbacks", 0) for p in st])
        self.reached = np.array([p.get("reached", 0) for p in st])
        self.is_3d = len(self.pos) == 3
        # the plan each robot commanded at each step (nan: no command recorded)
        K1 = sc.K + 1
        self.plans = np.full((len(self.steps), self.n, K1, len(self.pos)), np.nan)
        self.cmd_ok = np.zeros((len(self.steps), self.n), dtype=bool)
        self.cmd_bad = np.zeros((len(self.steps), self.n), dtype=bool)
        col = {int(s): k for k, s in enumerate(self.steps)}
        for _, i, c in log.cmds:
            k = col.get(int(c.get("step", -1)))
            if k is None:
                continue
            if "x" in c and c["x"].shape == (K1, sc.model.nx):
                self.plans[k, i] = c["x"][:, self.pos]
            ok = bool(c.get("ok", True))
            self.cmd_ok[k, i] |= ok
            self.cmd_bad[k, i] |= not ok
        self.iters = sorted({t for m in log.metrics.values() for t in m})

    @property
    def method(self) -> str:
        return self.log.schedule.method

    def title(self, what: str) -> str:
        d = self.log.schedule.delay
        name = f"{self.method.upper()}-ADMM" if self.method != "fc" else "FC-Opt"
        verdict = ""
        fin = self.log.sim_final
        if fin is not None:
            m = fin["metrics"]
            ms = m.get("makespan_s")
            verdict = f": {'success' if m.get('success') else 'failure'} ({m.get('end', '')}" + (f", makespan {ms:.2f} s)" if ms else ")")
        return f"{what}\n{self.sc.name} MPC, {name}, N={self.n}, P_delay={d.delay_prob:g}, d_max={d.max_delay}, seed={d.seed}{verdict}\nrun {self.log.run}"

    def separations(self) -> tuple[np.ndarray, np.ndarray]:
        """(S,) closest pair per state, (N, S) each robot's nearest neighbour."""
        d = np.linalg.norm(self.p[:, None] - self.p[None, :], axis=-1)
        d[np.arange(self.n), np.arange(self.n)] = np.inf
        return d.min(axis=(0, 1)), d.min(axis=1)

    def residuals(self):
        """Iterations, 2-norm over agents of primal / dual at each iteration, per agent (N, T)."""
        T = self.iters
        pa = np.full((self.n, len(T)), np.nan)
        da = np.full((self.n, len(T)), np.nan)
        col = {t: k for k, t in enumerate(T)}
        for i, m in self.log.metrics.items():
            if not 0 <= i < self.n:
                continue
            for t, p in m.items():
                pa[i, col[t]], da[i, col[t]] = p.primal, p.dual
        return np.array(T), np.sqrt(np.nansum(pa**2, axis=0)), np.sqrt(np.nansum(da**2, axis=0)), pa, da

    def solve_ms_per_step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Steps with solves, and the median and max solve time of each step (all agents, all its iterations)."""
        by: dict[int, list[float]] = {}
        for m in self.log.metrics.values():
            for t, p in m.items():
                by.setdefault(t // self.I, []).extend(p.solve_ms)
        s = np.array(sorted(k for k, v in by.items() if v))
        return s, np.array([np.median(by[k]) for k in s]), np.array([np.max(by[k]) for k in s])

    def fallbacks_per_step(self) -> np.ndarray:
        """Fallbacks applied at each step (from the cumulative count on the states)."""
        return np.diff(self.fallbacks_cum, prepend=self.fallbacks_cum[0] if self.steps[0] > 0 else 0)


def _boxes(ax, sc) -> None:
    from matplotlib.patches import Rectangle

    for b in sc.boxes:
        ax.add_patch(Rectangle((b.center[0] - b.half[0], b.center[1] - b.half[1]), 2 * b.half[0], 2 * b.half[1], color=b.color[:3], alpha=0.35, lw=0))


def write_mpc_plots(log: RunLog, out_dir: Path, dpi: int = 110) -> list[Path]:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch

    v = MpcView(log)
    plt, save, paths = figure_writer(out_dir, dpi)
    cols = _agent_colors(v.n)

    # ---- trajectories: top-down (and altitude over time for drones) ------------------------------
    if v.is_3d:
        fig, (ax, axz) = plt.subplots(1, 2, figsize=(11.5, 5.4), gridspec_kw={"width_ratios": [1.15, 1]})
    else:
        fig, ax = plt.subplots(figsize=(6.6, 6.2))
    _boxes(ax, v.sc)
    for i in range(v.n):
        c = cols[i]
        xy = v.p[i, :, :2]
        ax.plot(*xy.T, color=c, lw=1.6)
        ax.add_patch(Circle(xy[0], v.r_min / 2, fill=False, color=c, lw=0.9, ls=":"))
        ax.add_patch(Circle(xy[-1], v.r_min / 2, color=c, alpha=0.5, lw=0))
        ax.annotate(str(i), xy[0], textcoords="offset points", xytext=(4, 4), fontsize=8, color=c)
        g = v.goals[:, i, :][:, v.pos[:2]]
        keep = np.r_[True, np.any(np.abs(np.diff(g, axis=0)) > 1e-9, axis=1)]  # each goal once, in order
        gs = g[keep]
        ax.scatter(gs[:, 0], gs[:, 1], color=c, marker="x", s=44, zorder=3)
        if len(gs) > 1:
            for k, q in enumerate(gs):
                ax.annotate(f"{i}.{k}", q, textcoords="offset points", xytext=(3, -9), fontsize=6, color=c)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    handles = [
        Line2D([], [], color="k", lw=1.6, label="executed (sim/state)"),
        Line2D([], [], color="k", ls=":", label=f"start, footprint Ø r_min = {v.r_min:g} m"),
        Patch(color="grey", alpha=0.5, label="last observed position"),
        Line2D([], [], color="k", marker="x", ls="", label="goal" + (" (i.k: robot i's k-th)" if np.any(np.abs(np.diff(v.goals, axis=0)) > 1e-9) else "")),
    ]
    if v.sc.boxes:
        handles.append(Patch(color=v.sc.boxes[0].color[:3], alpha=0.35, label="scenery"))
    ax.legend(handles=handles, loc="best", fontsize=7, framealpha=0.85)
    if v.is_3d:
        for i in range(v.n):
            axz.plot(v.t, v.p[i, :, 2], color=cols[i], lw=1.4, label=f"drone {i}")
            axz.axhline(v.goals[-1, i, v.pos[2]], color=cols[i], ls="--", lw=0.7, alpha=0.7)
        axz.set_xlabel("sim time [s]")
        axz.set_ylabel("altitude z [m]")
        axz.grid(alpha=0.3)
        axz.plot([], [], color="grey", ls="--", lw=0.7, label="goal altitude")
        axz.legend(fontsize=7, ncol=2)
        axz.set_title("Altitude over time", fontsize=9)
        ax.set_title("Top-down (x-y)", fontsize=9)
        fig.suptitle(v.title("Executed trajectories (colour = robot id)"), fontsize=9)
    else:
        ax.set_title(v.title("Executed trajectories (colour = robot id)"), fontsize=9)
    save(fig, "trajectories")

    # ---- separation over time -------------------------------------------------------------------
    dmin, nearest = v.separations()
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    limits = [(v.r_min, "--", 1.5, f"r_min = {v.r_min:g} m (collision below)"), (v.r_min + v.margin, ":", 1.0, f"r_min + planning margin = {v.r_min + v.margin:g} m")]
    k = separation_lines(ax, v.t, dmin, nearest, cols, limits)
    ax.annotate(f"min {dmin[k]:.3f} m at {v.t[k]:.2f} s", (v.t[k], dmin[k]), textcoords="offset points", xytext=(8, -30), fontsize=8, arrowprops=dict(arrowstyle="-", lw=0.6))
    ax.set_xlabel("sim time [s]")
    fin = nearest[np.isfinite(nearest)]
    ax.set_ylim(0, max(float(np.max(fin)) * 1.05 if fin.size else 0, v.r_min * 2))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(v.title(f"Separation over time (observed states, one per control step of {v.dt:g} s)"), fontsize=9)
    save(fig, "separation")

    # ---- residuals: per ADMM iteration, and at the end of each step (what summary.json reports) ---
    T, pr, du, pa, da = v.residuals()
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7.6, 6.4))
    if len(T):
        for i in range(v.n):
            ax.semilogy(T, pa[i], color="tab:blue", lw=0.5, alpha=0.25)
            ax.semilogy(T, da[i], color="tab:orange", lw=0.5, alpha=0.25)
        ax.semilogy(T, pr, color="tab:blue", lw=1.3, label="primal (2-norm over agents)")
        ax.semilogy(T, du, color="tab:orange", lw=1.3, label="dual (2-norm over agents)")
        ax.plot([], [], color="grey", lw=0.5, alpha=0.5, label="per agent (thin)")
        end = (T % v.I) == v.I - 1
        ax2.semilogy(v.t[0] + (T[end] // v.I - v.steps[0]) * v.dt, pr[end], color="tab:blue", marker="o", ms=3, lw=1.3, label="primal at the step's last iteration")
        ax2.semilogy(v.t[0] + (T[end] // v.I - v.steps[0]) * v.dt, du[end], color="tab:orange", marker="s", ms=3, lw=1.3, label="dual at the step's last iteration")
        ax2.legend(fontsize=8)
    ax.set_xlabel(f"ADMM iteration (global counter, {v.I} per control step)")
    ax.set_ylabel("residual [state/input units]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(v.title("Primal and dual residuals"), fontsize=9)
    ax2.set_xlabel("sim time of the control step [s]")
    ax2.set_ylabel("residual [state/input units]")
    ax2.grid(alpha=0.3, which="both")
    save(fig, "residuals")

    # ---- staleness, solve time --------------------------------------------------------------------
    gl, lg = v.staleness()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    staleness_hist(ax, gl, lg)
    ax.set_title(v.title("Staleness of consumed messages"), fontsize=9)
    save(fig, "staleness")

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7.0, 6.4))
    solve_time_hist(ax, np.asarray(v.solve_ms()))
    ax.set_title(v.title("Local solve times"), fontsize=9)
    s, med, mx = v.solve_ms_per_step()
    if len(s):
        ts = v.t[0] + (s - v.steps[0]) * v.dt
        ax2.plot(ts, med, color="tab:blue", marker="o", ms=3, lw=1.2, label="median per control step")
        ax2.plot(ts, mx, color="tab:red", lw=1.0, alpha=0.7, label="slowest solve of the step")
        ax2.set_yscale("log")
        ax2.legend(fontsize=8)
    ax2.set_xlabel("sim time of the control step [s]")
    ax2.set_ylabel("OSQP solve time [ms] (log)")
    ax2.grid(alpha=0.3, which="both")
    save(fig, "solve_time")

    # ---- fallbacks per step ----------------------------------------------------------------------
    fb = v.fallbacks_per_step()
    missing = (~v.cmd_ok & ~v.cmd_bad).sum(axis=1)[:-1] if len(v.steps) > 1 else np.zeros(0, int)
    bad = v.cmd_bad.sum(axis=1)[:-1] if len(v.steps) > 1 else np.zeros(0, int)
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    ts = v.t[:-1]
    w = 0.8 * v.dt
    ax.bar(v.t, fb, width=w, color="tab:red", alpha=0.8, label=f"fallbacks applied ({int(fb.sum())} in all)")
    nz = lambda a: (ts[a > 0], a[a > 0])  # noqa: E731  (zeros would hide the bars)
    ax.plot(*nz(bad), ls="", marker="v", color="tab:purple", ms=5, label=f"commands with ok = false ({int(bad.sum())})")
    ax.plot(*nz(missing), ls="", marker="^", color="tab:grey", ms=4, label=f"no command recorded for the step ({int(missing.sum())})")
    ax.set_ylim(-0.3, max(v.n, 1) + 0.5)
    ax.set_xlabel("sim time [s]")
    ax.set_ylabel("robots in the step")
    ax.grid(alpha=0.3)
    axr = ax.twinx()
    axr.plot(v.t, v.reached, color="tab:green", lw=1.4, label="robots at their goal" if v.sc.name != "warehouse" else "deliveries so far")
    axr.set_ylabel("deliveries so far" if v.sc.name == "warehouse" else "robots at their goal", color="tab:green")
    axr.set_ylim(-0.3, max(v.n, int(v.reached.max()) if v.reached.size else 0) + 0.5)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = axr.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
    ax.set_title(v.title("Fallbacks per control step (sim/state) and commands (cmd)"), fontsize=9)
    save(fig, "fallbacks")
    return paths


def render_mpc_gif(log: RunLog, out: Path, max_frames: int = 150, dpi: int = 90) -> tuple[Path, int]:
    """Robots (from sim/state), their goals (as the states say), the planned horizons (from cmd)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    v = MpcView(log)
    S = len(v.steps)
    frames = list(np.unique(np.linspace(0, S - 1, min(S, max_frames)).round().astype(int)))
    cols = _agent_colors(v.n)
    p = v.p[..., :2]
    plans_xy = v.plans[..., :2].reshape(-1, 2)
    corners = [np.array(b.center[:2]) + sgn * np.array(b.half[:2]) for b in v.sc.boxes for sgn in (-1, 1)]
    allp = np.concatenate([p.reshape(-1, 2), v.goals[..., v.pos[:2]].reshape(-1, 2), plans_xy[np.isfinite(plans_xy).all(1)], np.reshape(corners, (-1, 2))])
    lo, hi = allp.min(0) - v.r_min, allp.max(0) + v.r_min
    aspect = float(np.clip((hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-9), 0.4, 1.6))
    fig, ax = plt.subplots(figsize=(6.0, 6.0 * aspect * 0.85 + 1.9))
    top_down_axes(ax, lo, hi, v.title("Receding-horizon run" + (" (top-down)" if v.is_3d else "")), 8)
    _boxes(ax, v.sc)
    trails = [ax.plot([], [], color=cols[i], lw=1.1, alpha=0.6)[0] for i in range(v.n)]
    plans = [ax.plot([], [], color=cols[i], lw=1.0, ls="--")[0] for i in range(v.n)]
    goals = [ax.plot([], [], marker="x", color=cols[i], ms=8, mew=2, ls="")[0] for i in range(v.n)]
    discs = [ax.add_patch(Circle(p[i, 0], v.r_min / 2, color=cols[i], alpha=0.55)) for i in range(v.n)]
    heads = [ax.plot([], [], color="k", lw=1.2)[0] for i in range(v.n)]
    # the status line lives under the axes, where it never hides a robot
    label = fig.text(0.02, 0.01, "", va="bottom", fontsize=8, family="monospace")
    ax.legend(
        handles=[
            Circle((0, 0), 1, color="grey", alpha=0.55, label=f"robot (sim/state), Ø r_min = {v.r_min:g} m"),
            Line2D([], [], color="grey", ls="--", label="planned horizon (cmd)"),
            Line2D([], [], color="grey", marker="x", ls="", mew=2, label="goal (sim/state)"),
        ],
        loc="upper center",
        bbox_to_anchor=(0.5, -0.11),
        ncol=3,
        fontsize=7,
    )
    dmin, _ = v.separations()
    heading = v.x[..., 2] if v.sc.model.name == "dubins" else None
    fb = v.fallbacks_cum
    reached = "deliveries" if v.sc.name == "warehouse" else "at goal"

    def draw(k: int):
        for i in range(v.n):
            trails[i].set_data(p[i, : k + 1, 0], p[i, : k + 1, 1])
            plans[i].set_data(v.plans[k, i, :, 0], v.plans[k, i, :, 1])
            g = v.goals[k, i, v.pos[:2]]
            goals[i].set_data([g[0]], [g[1]])
            discs[i].center = (p[i, k, 0], p[i, k, 1])
            discs[i].set_edgecolor("red" if dmin[k] < v.r_min else "none")
            if heading is not None:
                th, r = heading[i, k], v.r_min / 2
                heads[i].set_data([p[i, k, 0], p[i, k, 0] + r * np.cos(th)], [p[i, k, 1], p[i, k, 1] + r * np.sin(th)])
        z = f"\naltitude {v.p[:, k, 2].min():.2f}..{v.p[:, k, 2].max():.2f} m" if v.is_3d else ""
        label.set_text(f"step {v.steps[k]:>3}  t = {v.t[k]:5.2f} s  closest pair {dmin[k]:.3f} m" + (" < r_min!" if dmin[k] < v.r_min else "") + f"\n{reached} {v.reached[k]}  fallbacks so far {fb[k]}" + z)
        return [*trails, *plans, *goals, *discs, *heads, label]

    span = float(v.t[frames[-1]] - v.t[frames[0]]) if len(frames) > 1 else 0.0
    fps = max(1, min(20, int(round(len(frames) / span)))) if span > 0 else 1
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(out, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    return out, len(frames)
