"""The figures of one run, from its recording alone, for either schedule.

Every run: trajectories, separation over time, primal and dual residuals, staleness of the
consumed messages, local solve times. One-shot runs add the penalty of every link by iteration
(ρ, what DA-ADMM adapts); receding-horizon runs the residuals and solve times per control step and
the fallbacks per step. Positions, goals and plans come from `swarm.replay.view.RunView`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm.recorder.log import RunLog
from swarm.replay.render import agent_colors, draw_boxes
from swarm.replay.view import RunView

__all__ = ["figure_writer", "plot_names", "separation_lines", "solve_time_hist", "staleness_hist", "write_plots"]


def plot_names(receding: bool) -> tuple[str, ...]:
    """The figures `write_plots` draws for a run of either schedule (file names without .png)."""
    return ("trajectories", "separation", "residuals") + (("staleness", "solve_time", "fallbacks", "safety") if receding else ("rho", "staleness", "solve_time"))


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
    ax.set_xlabel("solve time per local QP [ms] (log scale)")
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


def write_plots(log: RunLog, out_dir: Path, dpi: int = 110, progress=None) -> list[Path]:
    """Every figure of `plot_names(log.receding)` as out_dir/<name>.png; returns the paths.
    `progress(figures written, figures)`."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch

    v = RunView.of_log(log)
    plt, save_fig, paths = figure_writer(out_dir, dpi)
    n_figures = len(plot_names(v.receding))

    def save(fig, name: str) -> None:
        save_fig(fig, name)
        if progress is not None:
            progress(len(paths), n_figures)

    cols = agent_colors(v.n)
    when = "sim time [s]" if v.receding else "time [s]"

    # ---- trajectories: top-down (and altitude over time for drones) ------------------------------
    if v.is_3d:
        fig, (ax, axz) = plt.subplots(1, 2, figsize=(11.5, 5.4), gridspec_kw={"width_ratios": [1.15, 1]})
    else:
        fig, ax = plt.subplots(figsize=(6.6, 6.2))
    draw_boxes(ax, v.boxes)
    for i in range(v.n):
        c = cols[i]
        xy = v.p[i, :, :2]
        ax.plot(*xy.T, color=c, lw=1.6)
        ax.add_patch(Circle(xy[0], v.r_min / 2, fill=False, color=c, lw=0.9, ls=":"))
        ax.add_patch(Circle(xy[-1], v.r_min / 2, color=c, alpha=0.5, lw=0))
        ax.annotate(str(i), xy[0], textcoords="offset points", xytext=(4, 4), fontsize=8, color=c)
        g = v.goals[:, i, :2]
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
        Line2D([], [], color="k", lw=1.6, label=f"trajectory ({v.source})"),
        Line2D([], [], color="k", ls=":", label=f"start, footprint Ø r_min = {v.r_min:g} m"),
        Patch(color="grey", alpha=0.5, label="last position"),
        Line2D([], [], color="k", marker="x", ls="", label="goal" + (" (i.k: robot i's k-th)" if np.any(np.abs(np.diff(v.goals, axis=0)) > 1e-9) else "")),
    ]
    if v.boxes:
        handles.append(Patch(color=v.boxes[0].color[:3], alpha=0.35, label="scenery"))
    ax.legend(handles=handles, loc="best", fontsize=7, framealpha=0.85)
    if v.is_3d:
        for i in range(v.n):
            axz.plot(v.t, v.p[i, :, 2], color=cols[i], lw=1.4, label=f"drone {i}")
            axz.axhline(v.goals[-1, i, 2], color=cols[i], ls="--", lw=0.7, alpha=0.7)
        axz.set_xlabel(when)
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
    limits = [(v.r_min, "--", 1.5, f"r_min = {v.r_min:g} m (collision below)")]
    if v.margin > 0:
        limits.append((v.r_min + v.margin, ":", 1.0, f"r_min + planning margin = {v.r_min + v.margin:g} m"))
    k = separation_lines(ax, v.t, dmin, nearest, cols, limits)
    ax.annotate(f"min {dmin[k]:.3f} m at {v.t[k]:.2f} s", (v.t[k], dmin[k]), textcoords="offset points", xytext=(8, -30), fontsize=8, arrowprops=dict(arrowstyle="-", lw=0.6))
    ax.set_xlabel(when)
    fin = nearest[np.isfinite(nearest)]
    ax.set_ylim(0, max(float(np.max(fin)) * 1.05 if fin.size else 0, v.r_min * 2))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(v.title(f"Separation over time ({v.source}, " + (f"one per control step of {v.dt:g} s)" if v.receding else f"knots every {v.dt:g} s)")), fontsize=9)
    save(fig, "separation")

    # ---- residuals: per ADMM iteration, and at the end of each step (what summary.json reports) ---
    T, pr, du, pa, da = v.residuals()
    fig, axes = plt.subplots(2 if v.receding else 1, 1, figsize=(7.6, 6.4 if v.receding else 4.0), squeeze=False)
    ax, ax2 = axes[0, 0], (axes[1, 0] if v.receding else None)
    I = v.iters_per_step
    if len(T):
        for i in range(v.n):
            ax.semilogy(T, pa[i], color="tab:blue", lw=0.5, alpha=0.25)
            ax.semilogy(T, da[i], color="tab:orange", lw=0.5, alpha=0.25)
        ax.semilogy(T, pr, color="tab:blue", lw=1.3, label="primal (2-norm over agents)")
        ax.semilogy(T, du, color="tab:orange", lw=1.3, label="dual (2-norm over agents)")
        ax.plot([], [], color="grey", lw=0.5, alpha=0.5, label="per agent (thin)")
    if len(T) and ax2 is not None:
        end = (T % I) == I - 1
        te = v.t[0] + (T[end] // I - v.steps[0]) * v.dt
        ax2.semilogy(te, pr[end], color="tab:blue", marker="o", ms=3, lw=1.3, label="primal at the step's last iteration")
        ax2.semilogy(te, du[end], color="tab:orange", marker="s", ms=3, lw=1.3, label="dual at the step's last iteration")
        ax2.legend(fontsize=8)
        ax2.set_xlabel("sim time of the control step [s]")
        ax2.set_ylabel("residual [state/input units]")
        ax2.grid(alpha=0.3, which="both")
    ax.set_xlabel(f"ADMM iteration (global counter, {I} per control step)" if v.receding else "ADMM iteration")
    ax.set_ylabel("residual [state/input units]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(v.title("Primal and dual residuals"), fontsize=9)
    save(fig, "residuals")

    if not v.receding:
        # ---- rho per link (one-shot): mean over links on top, every link as a heat-map row below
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
        ax.set_title(v.title(r"State penalty per link (DA-ADMM: $\rho_{base}/(1+d)$, d = staleness of $z_j$ at i)"), fontsize=9)
        save(fig, "rho")

    # ---- staleness, solve time --------------------------------------------------------------------
    gl, lg = v.staleness()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    staleness_hist(ax, gl, lg)
    ax.set_title(v.title("Staleness of consumed messages"), fontsize=9)
    save(fig, "staleness")

    fig, axes = plt.subplots(2 if v.receding else 1, 1, figsize=(7.0, 6.4 if v.receding else 4.0), squeeze=False)
    ax = axes[0, 0]
    solve_time_hist(ax, np.asarray(v.solve_ms()))
    ax.set_title(v.title("Local solve times"), fontsize=9)
    if not v.receding:
        save(fig, "solve_time")
        return paths
    ax2 = axes[1, 0]
    s, med, mx = v.solve_ms_per_step()
    if len(s):
        ts = v.t[0] + (s - v.steps[0]) * v.dt
        ax2.plot(ts, med, color="tab:blue", marker="o", ms=3, lw=1.2, label="median per control step")
        ax2.plot(ts, mx, color="tab:red", lw=1.0, alpha=0.7, label="slowest solve of the step")
        ax2.set_yscale("log")
        ax2.legend(fontsize=8)
    ax2.set_xlabel("sim time of the control step [s]")
    ax2.set_ylabel("solve time [ms] (log)")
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
    nz = lambda a: (ts[a > 0], a[a > 0])
    ax.plot(*nz(bad), ls="", marker="v", color="tab:purple", ms=5, label=f"commands with ok = false ({int(bad.sum())})")
    ax.plot(*nz(missing), ls="", marker="^", color="tab:grey", ms=4, label=f"no command recorded for the step ({int(missing.sum())})")
    ax.set_ylim(-0.3, max(v.n, 1) + 0.5)
    ax.set_xlabel("sim time [s]")
    ax.set_ylabel("robots in the step")
    ax.grid(alpha=0.3)
    axr = ax.twinx()
    axr.plot(v.t, v.reached, color="tab:green", lw=1.4, label=v.progress_label)
    axr.set_ylabel(v.progress_label, color="tab:green")
    axr.set_ylim(-0.3, max(v.n, int(v.reached.max()) if v.reached.size else 0) + 0.5)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = axr.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
    ax.set_title(v.title("Fallbacks per control step (sim/state) and commands (cmd)"), fontsize=9)
    save(fig, "fallbacks")

    # ---- safety filter interventions per step ----------------------------------------------------
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7.0, 5.5), sharex=True)
    sd = v.safety_delta if v.safety_delta is not None else np.full((len(v.t), v.n), np.nan)
    filtered = np.isfinite(sd)
    if filtered.any():
        changed = (sd > 0) & filtered
        brake = v.safety_brake & filtered
        ax.bar(v.t, changed.sum(axis=1), width=w, color="tab:orange", alpha=0.85, label=f"commands changed ({int(changed.sum())} robot-steps)")
        ax.bar(v.t, brake.sum(axis=1), width=w, color="tab:red", alpha=0.9, label=f"of which braked: no solution ({int(brake.sum())})")
        for i in range(v.n):
            d = np.where(changed[:, i], sd[:, i], np.nan)
            ax2.plot(v.t, d, ls="", marker=".", ms=4, color=plt.cm.tab10(i % 10), label=f"robot {i}" if v.n <= 10 else None)
        ax2.set_ylabel("change of the command\n(|Δu| / input range)")
        if v.n <= 10:
            ax2.legend(fontsize=7, ncol=5)
    else:
        ax.text(0.5, 0.5, "the safety filter was off in this run", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylim(-0.3, max(v.n, 1) + 0.5)
    ax.set_ylabel("robots in the step")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right") if filtered.any() else None
    ax2.set_xlabel("sim time [s]")
    ax2.grid(alpha=0.3)
    ax.set_title(v.title("Safety filter: interventions per control step (cmd)"), fontsize=9)
    save(fig, "safety")
    return paths
