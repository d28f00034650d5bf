"""Figures of one run, from its recording alone: trajectories, separation, residuals, ρ, staleness, solve times."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.scenarios.trajopt import circle_swap
from swarm.core.errors import RecordingError
from swarm.recorder.iteration import solve_values
from swarm.recorder.log import RunLog

__all__ = ["RunView", "write_plots", "PLOTS", "staleness_hist", "solve_time_hist", "figure_writer", "separation_lines"]

PLOTS = ("trajectories", "separation", "residuals", "rho", "staleness", "solve_time")


class MetricsView:
    """What both replay views read from the agents' iteration records (``self.log.metrics``)."""

    def staleness(self) -> tuple[list[int], list[int]]:
        ps = [p for m in self.log.metrics.values() for p in m.values()]
        return [v for p in ps for v in p.stale_gl], [v for p in ps for v in p.stale_lg]

    def solve_ms(self) -> list[float]:
        return solve_values(p for m in self.log.metrics.values() for p in m.values())


class RunView(MetricsView):
    """Arrays the figures need, derived from a RunLog: positions over time, metrics by iteration."""

    def __init__(self, log: RunLog) -> None:
        self.log = log
        plan = log.schedule
        self.problem = circle_swap(plan.scenario, seed=plan.seed)
        m = self.problem.model
        self.pos_idx = list(m.pos_idx)
        self.dt = float(m.dt)
        self.r_min = float(self.problem.r_min)
        self.n = log.n
        self.goals = np.asarray(self.problem.goals)[:, self.pos_idx]
        self.starts = np.asarray(self.problem.x0)[:, self.pos_idx]
        self.method = plan.admm.method
        # positions (N, T, d) over time (s): the exported plans (trajectory optimisation: the plan is what executes)
        xs = {i: log.finals[i]["x"] for i in log.finals} or log.plans
        if len(xs) < self.n:
            xs = {**log.plans, **xs}
        if len(xs) < self.n:
            raise RecordingError(f"plans of {len(xs)}/{self.n} agents in the chosen window: nothing to draw for the others (widen --from/--to)")
        self.source = "final plans" if len(log.finals) == self.n else "latest plans"
        self.p = np.stack([xs[i][:, self.pos_idx] for i in sorted(xs)])
        self.t = np.arange(self.p.shape[1]) * self.dt
        # per-iteration metrics
        self.iters = sorted({t for m_ in log.metrics.values() for t in m_})

    def separations(self) -> tuple[np.ndarray, np.ndarray]:
        """(T,) smallest distance between any two robots at each time, (N, T) each robot's nearest."""
        d = np.linalg.norm(self.p[:, None] - self.p[None, :], axis=-1)  # (N, N, T)
        d[np.arange(self.n), np.arange(self.n)] = np.inf
        return d.min(axis=(0, 1)), d.min(axis=1)

    def residuals(self) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Iterations, overall primal/dual (2-norm over agents) and per-agent (N, T) arrays (nan where missing)."""
        T = self.iters
        pa = np.full((self.n, len(T)), np.nan)
        da = np.full((self.n, len(T)), np.nan)
        for i, m in self.log.metrics.items():
            for k, t in enumerate(T):
                if t in m:
                    pa[i, k], da[i, k] = m[t].primal, m[t].dual
        return T, np.sqrt(np.nansum(pa**2, axis=0)), np.sqrt(np.nansum(da**2, axis=0)), pa, da

    def rho_links(self) -> dict[tuple[int, int], tuple[list[int], list[float]]]:
        """ρ^i_j by iteration for every link i -> j (j != i): ρ is over i's neighbourhood, itself first."""
        out: dict[tuple[int, int], tuple[list[int], list[float]]] = {}
        for i, m in sorted(self.log.links.items()):
            for t, (src, rho) in sorted(m.items()):
                for j, r in zip([i] + list(src), rho):
                    if j != i:
                        ts, rs = out.setdefault((i, j), ([], []))
                        ts.append(t)
                        rs.append(r)
        return out


def _agent_colors(n: int):
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if n <= 10 else "turbo"]
    return [cmap(i % 10) if n <= 10 else cmap(i / max(1, n - 1)) for i in range(n)]


def _title(v: RunView, what: str) -> str:
    d = v.log.schedule.delay
    return f"{what}\n{v.method.upper()}-ADMM, N={v.n}, P_delay={d.delay_prob:g}, d_max={d.max_delay}, seed={d.seed}  (run {v.log.deploy.get('run', '')})"


def staleness_hist(ax, gl: list[int], lg: list[int]) -> None:
    """Stacked histogram of the staleness of consumed consensus (z) and copy messages."""
    hi = max([0, *gl, *lg])
    bins = np.arange(-0.5, hi + 1.5, 1.0)
    ax.hist([gl, lg], bins=bins, label=[f"consensus z at the agent ({len(gl)})", f"copies at the owner ({len(lg)})"], color=["tab:green", "tab:purple"], rwidth=0.85, stacked=True)
    ax.set_xticks(range(hi + 1))
    ax.set_xlabel("staleness of the consumed message [iterations]")
    ax.set_ylabel("messages consumed")
    allv = gl + lg
    if allv:
        ax.axvline(np.mean(allv), color="k", ls="--", lw=1.2, label=f"mean {np.mean(allv):.2f}")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)


def solve_time_hist(ax, sm: np.ndarray) -> None:
    """Log-binned histogram of the local QP solve times with median and p95."""
    if sm.size:
        lo, hi_ = max(sm.min(), 1e-3), max(sm.max(), 1e-2)
        ax.hist(sm, bins=np.logspace(np.log10(lo), np.log10(hi_ * 1.01), 40), color="tab:blue", alpha=0.8, label=f"QP solves ({sm.size})")
        ax.set_xscale("log")
        med, p95 = np.median(sm), np.percentile(sm, 95)
        ax.axvline(med, color="k", ls="--", lw=1.2, label=f"median {med:.2f} ms")
        ax.axvline(p95, color="red", ls=":", lw=1.5, label=f"p95 {p95:.2f} ms")
    ax.set_xlabel("OSQP solve time per local QP [ms] (log scale)")
    ax.set_ylabel("solves")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)


def figure_writer(out_dir: Path, dpi: int):
    """pyplot on the Agg backend, `save(fig, name)` (writes out_dir/name.png and closes the figure)
    and the list of the paths it wrote."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []

    def save(fig, name: str) -> None:
        p = out_dir / f"{name}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=dpi)
        plt.close(fig)
        paths.append(p)

    return plt, save, paths


def separation_lines(ax, t: np.ndarray, dmin: np.ndarray, nearest: np.ndarray, cols, limits: list[tuple[float, str, float, str]]) -> int:
    """Each robot's nearest neighbour (thin, its colour), the closest pair (black) and the distance
    limits (red; `(distance, linestyle, linewidth, label)` each) over time; returns the index of the
    closest approach."""
    for i in range(len(nearest)):
        ax.plot(t, nearest[i], color=cols[i], lw=0.8, alpha=0.45)
    ax.plot(t, dmin, color="k", lw=2.0, label="closest pair")
    for y, ls, lw, label in limits:
        ax.axhline(y, color="red", ls=ls, lw=lw, label=label)
    ax.plot([], [], color="grey", lw=0.8, alpha=0.6, label="each robot's nearest neighbour")
    ax.set_ylabel("distance between robot centres [m]")
    return int(np.argmin(dmin))


def write_plots(log: RunLog, out_dir: Path, dpi: int = 110) -> list[Path]:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    v = RunView(log)
    plt, save, paths = figure_writer(out_dir, dpi)
    cols = _agent_colors(v.n)

    # ---- trajectories --------------------------------------------------------------------------
    three_d = v.p.shape[-1] == 3
    fig = plt.figure(figsize=(6.4, 6.0))
    ax = fig.add_subplot(projection="3d") if three_d else fig.add_subplot()
    for i in range(v.n):
        c = cols[i]
        ax.plot(*v.p[i].T, color=c, lw=1.6)
        ax.scatter(*v.starts[i], color=c, marker="o", s=28)
        ax.scatter(*v.goals[i], color=c, marker="x", s=40)
        if not three_d:
            ax.add_patch(Circle(v.starts[i], v.r_min / 2, fill=False, color=c, lw=0.8, ls=":"))
            ax.annotate(str(i), v.starts[i], textcoords="offset points", xytext=(4, 4), fontsize=8, color=c)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if three_d:
        ax.set_zlabel("z [m]")
    else:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    handles = [
        Line2D([], [], color="k", lw=1.6, label=f"trajectory ({v.source})"),
        Line2D([], [], color="k", marker="o", ls="", label="start"),
        Line2D([], [], color="k", marker="x", ls="", label="goal"),
    ]
    if not three_d:
        handles.append(Line2D([], [], color="k", ls=":", label=f"footprint (diameter r_min = {v.r_min:g} m)"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.85)
    ax.set_title(_title(v, "Trajectories (colour = agent id)"), fontsize=9)
    save(fig, "trajectories")

    # ---- separation -----------------------------------------------------------------------------
    dmin, nearest = v.separations()
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    k = separation_lines(ax, v.t, dmin, nearest, cols, [(v.r_min, "--", 1.5, f"r_min = {v.r_min:g} m")])
    ax.annotate(f"min {dmin[k]:.3f} m at {v.t[k]:.2f} s", (v.t[k], dmin[k]), textcoords="offset points", xytext=(10, -14), fontsize=8)
    ax.set_xlabel("time [s]")
    ax.set_ylim(0, max(float(np.nanmax(nearest[np.isfinite(nearest)])) * 1.05, v.r_min * 1.5))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(_title(v, f"Separation over time ({v.source}, knots every {v.dt:g} s)"), fontsize=9)
    save(fig, "separation")

    # ---- residuals ------------------------------------------------------------------------------
    T, pr, du, pa, da = v.residuals()
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    if T:
        for i in range(v.n):
            ax.semilogy(T, pa[i], color="tab:blue", lw=0.6, alpha=0.3)
            ax.semilogy(T, da[i], color="tab:orange", lw=0.6, alpha=0.3)
        ax.semilogy(T, pr, color="tab:blue", lw=2.0, marker="o", ms=3, label="primal ‖x̃−z̃‖+‖ũ−w̃‖ (2-norm over agents)")
        ax.semilogy(T, du, color="tab:orange", lw=2.0, marker="s", ms=3, label="dual ‖ρΔz̃‖+‖μΔw̃‖ (2-norm over agents)")
        ax.plot([], [], color="grey", lw=0.6, alpha=0.5, label="per agent (thin)")
    ax.set_xlabel("ADMM iteration")
    ax.set_ylabel("residual (state/input units: m, m/s, m/s²)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(_title(v, "Primal and dual residuals per iteration"), fontsize=9)
    save(fig, "residuals")

    # ---- rho per link: mean over links on top, every link as a heat-map row below -----------------
    links = v.rho_links()
    keys = sorted(links)
    T_all = sorted({t for ts, _ in links.values() for t in ts})
    fig, (ax, axh) = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True, gridspec_kw={"height_ratios": [1, 2.2]})
    rb = v.log.schedule.admm.rho_x
    if keys:
        M = np.full((len(keys), len(T_all)), np.nan)
        col = {t: k for k, t in enumerate(T_all)}
        for r, key in enumerate(keys):
            for t, val in zip(*links[key]):
                M[r, col[t]] = val
        ax.plot(T_all, np.nanmean(M, axis=0), color="k", lw=2.0, marker="o", ms=3, label="mean over links")
        ax.fill_between(T_all, np.nanmin(M, axis=0), np.nanmax(M, axis=0), color="tab:blue", alpha=0.2, label="min .. max over links")
        im = axh.imshow(M, aspect="auto", interpolation="nearest", cmap="viridis", vmin=0, vmax=rb, extent=(T_all[0] - 0.5, T_all[-1] + 0.5, len(keys) - 0.5, -0.5))
        cb = fig.colorbar(im, ax=axh, pad=0.01)
        cb.set_label(r"$\rho^i_j$")
        firsts = [r for r, key in enumerate(keys) if r == 0 or keys[r - 1][0] != key[0]]
        axh.set_yticks(firsts, [f"agent {keys[r][0]}" for r in firsts], fontsize=7)
        axh.set_ylabel(r"link i$\to$j (rows grouped by receiving agent i)", fontsize=8)
    ax.axhline(rb, color="grey", ls="--", lw=1.0, label=rf"$\rho_{{base}}$ = {rb:g}")
    ax.set_ylabel(r"$\rho^i_j$ (weight, no unit)")
    ax.set_ylim(0, rb * 1.1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right", ncol=3)
    axh.set_xlabel("ADMM iteration")
    ax.set_title(_title(v, r"State penalty per link (DA-ADMM: $\rho_{base}/(1+d)$, d = staleness of $z_j$ at i)"), fontsize=9)
    save(fig, "rho")

    # ---- staleness histogram -------------------------------------------------------------------
    gl, lg = v.staleness()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    staleness_hist(ax, gl, lg)
    ax.set_title(_title(v, "Staleness of consumed messages"), fontsize=9)
    save(fig, "staleness")

    # ---- solve time -----------------------------------------------------------------------------
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    solve_time_hist(ax, np.asarray(v.solve_ms()))
    ax.set_title(_title(v, "Local solve time distribution"), fontsize=9)
    save(fig, "solve_time")
    return paths
