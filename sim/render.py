"""Pictures of a receding-horizon run: robots (footprint r_min, heading), goals, planned horizons.

`render_mpc(result, out.gif)` animates an `MPCResult` (executed states, per-step plans,
per-step goals); `strip_mpc(result, out.png, k=4)` draws k snapshots side by side.
Top-down for every scenario (drones drawn in x-y with height as the marker size).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["render_mpc", "strip_mpc", "top_down_axes"]


def _colors(n: int):
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def top_down_axes(ax, lo, hi, title: str, fontsize: float) -> None:
    """Axes of a top-down view of lo..hi (x, y) at equal scale, in metres, gridded."""
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=fontsize)


class _Scene:
    def __init__(self, ax, res, title: str) -> None:
        from matplotlib.patches import Circle, Rectangle

        sc = res.scenario
        self.res, self.sc = res, sc
        self.p = res.x[..., :2]
        self.heading = res.x[..., 2] if sc.model.name == "dubins" else None
        self.cols = _colors(sc.n)
        allp = np.concatenate([self.p.reshape(-1, 2), res.goals[..., :2].reshape(-1, 2)])
        lo, hi = allp.min(0) - 0.6, allp.max(0) + 0.6
        top_down_axes(ax, lo, hi, title, 9)
        for b in sc.boxes:  # scenery (conveyor belts)
            ax.add_patch(Rectangle((b.center[0] - b.half[0], b.center[1] - b.half[1]), 2 * b.half[0], 2 * b.half[1], color=b.color[:3], alpha=0.35))
        n = sc.n
        self.trails = [ax.plot([], [], color=self.cols[i], lw=1.2, alpha=0.6)[0] for i in range(n)]
        self.plans = [ax.plot([], [], color=self.cols[i], lw=1.0, ls="--")[0] for i in range(n)]
        self.goals = [ax.plot([], [], marker="x", color=self.cols[i], ms=7, ls="")[0] for i in range(n)]
        self.discs = [ax.add_patch(Circle((0, 0), sc.r_min / 2, color=self.cols[i], alpha=0.55)) for i in range(n)]
        self.heads = [ax.plot([], [], color="black", lw=1.2)[0] for i in range(n)]
        self.label = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=8, family="monospace", bbox=dict(facecolor="white", alpha=0.8, lw=0))

    def draw(self, k: int):
        res, sc, p = self.res, self.sc, self.p
        T = res.plans.shape[0]
        kp = min(k, T - 1)
        d = np.linalg.norm(p[:, None, k] - p[None, :, k], axis=-1)
        d[np.arange(sc.n), np.arange(sc.n)] = np.inf
        for i in range(sc.n):
            self.trails[i].set_data(p[i, : k + 1, 0], p[i, : k + 1, 1])
            if T:
                self.plans[i].set_data(res.plans[kp, i, :, 0], res.plans[kp, i, :, 1])
                self.goals[i].set_data([res.goals[kp, i, 0]], [res.goals[kp, i, 1]])
            self.discs[i].center = (p[i, k, 0], p[i, k, 1])
            self.discs[i].set_edgecolor("red" if d[i].min() < sc.r_min else "none")
            if self.heading is not None:
                th = self.heading[i, k]
                r = sc.r_min / 2
                self.heads[i].set_data([p[i, k, 0], p[i, k, 0] + r * np.cos(th)], [p[i, k, 1], p[i, k, 1] + r * np.sin(th)])
        self.label.set_text(f"t = {k * sc.model.dt:5.2f} s\nclosest pair {d.min():.2f} m (r_min {sc.r_min:g})")
        return [*self.trails, *self.plans, *self.goals, *self.discs, *self.heads, self.label]


def _title(res) -> str:
    s = res.summary
    d = s["config"]["mpc"]["delay"]
    ok = "success" if s["success"] else "failure"
    mk = f", makespan {s['makespan_s']:.2f} s" if s.get("makespan_s") else ""
    return f"{s['scenario']}, {s['method'].upper()}-{'ADMM' if s['method'] != 'fc' else 'Opt'}, P_delay={d['delay_prob']}, seed {s['seed']}: {ok}{mk}"


def _legend(ax, sc) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    ax.legend(
        handles=[
            Circle((0, 0), 1, color="grey", alpha=0.55, label=f"robot, diameter r_min = {sc.r_min:g} m"),
            Line2D([], [], color="grey", ls="--", label="planned horizon"),
            Line2D([], [], color="grey", marker="x", ls="", label="goal"),
        ],
        loc="lower right",
        fontsize=7,
    )


def render_mpc(res, out: Path, max_frames: int = 100, dpi: int = 90) -> tuple[Path, int]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    T = res.x.shape[1]
    frames = list(np.unique(np.linspace(0, T - 1, min(T, max_frames)).round().astype(int)))
    fig, ax = plt.subplots(figsize=(5.6, 5.6))
    scene = _Scene(ax, res, _title(res))
    _legend(ax, res.scenario)
    anim = FuncAnimation(fig, scene.draw, frames=frames, blit=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fps = max(1, int(round(len(frames) / (T * res.scenario.model.dt))))
    anim.save(out, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    return out, len(frames)


def strip_mpc(res, out: Path, k: int = 4, dpi: int = 110) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = res.x.shape[1]
    idx = np.linspace(0, T - 1, k).round().astype(int)
    fig, axes = plt.subplots(1, k, figsize=(3.4 * k, 3.6))
    for a, t in zip(np.atleast_1d(axes), idx):
        s = _Scene(a, res, f"t = {t * res.scenario.model.dt:.2f} s")
        s.draw(int(t))
        s.label.set_visible(False)
    _legend(np.atleast_1d(axes)[-1], res.scenario)
    fig.suptitle(_title(res), fontsize=10)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
