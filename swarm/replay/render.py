"""The animation of a run and its strip of snapshots, from a `RunView` (either schedule).

Top-down for every scenario (drones drawn in x-y, their altitude in the status line): robots as
discs of diameter r_min (outlined red while closer than r_min to another), their headings, their
trails, their goals, and the planned horizons where the run has them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm.replay.view import RunView

__all__ = ["agent_colors", "draw_boxes", "render_gif", "render_strip", "top_down_axes"]


def agent_colors(n: int):
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if n <= 10 else "turbo"]
    return [cmap(i % 10) if n <= 10 else cmap(i / max(1, n - 1)) for i in range(n)]


def top_down_axes(ax, lo, hi, title: str, fontsize: float) -> None:
    """Axes of a top-down view of lo..hi (x, y) at equal scale, in metres, gridded."""
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=fontsize)


def draw_boxes(ax, boxes) -> None:
    """The scenery (conveyor belts) as filled rectangles."""
    from matplotlib.patches import Rectangle

    for b in boxes:
        ax.add_patch(Rectangle((b.center[0] - b.half[0], b.center[1] - b.half[1]), 2 * b.half[0], 2 * b.half[1], color=b.color[:3], alpha=0.35, lw=0))


def _extent(v: RunView) -> tuple[np.ndarray, np.ndarray]:
    pts = [v.p[..., :2].reshape(-1, 2), v.goals[..., :2].reshape(-1, 2)]
    if v.plans is not None:
        q = v.plans[..., :2].reshape(-1, 2)
        pts.append(q[np.isfinite(q).all(1)])
    pts += [np.array(b.center[:2]) + sgn * np.array(b.half[:2]) for b in v.boxes for sgn in (-1, 1)]
    allp = np.concatenate([np.reshape(a, (-1, 2)) for a in pts])
    return allp.min(0) - v.r_min, allp.max(0) + v.r_min


class _Scene:
    """The artists of one top-down axes, and `draw(k)` to put them at frame k."""

    def __init__(self, ax, v: RunView, title: str, fontsize: float) -> None:
        from matplotlib.patches import Circle

        self.v = v
        cols = agent_colors(v.n)
        lo, hi = _extent(v)
        top_down_axes(ax, lo, hi, title, fontsize)
        draw_boxes(ax, v.boxes)
        p = self.xy = v.p[..., :2]
        if v.plans is None:  # one-shot: the whole plan is known, drawn faint under the trail
            for i in range(v.n):
                ax.plot(*p[i].T, color=cols[i], lw=0.6, alpha=0.25)
        self.trails = [ax.plot([], [], color=cols[i], lw=1.2, alpha=0.7)[0] for i in range(v.n)]
        self.plans = [ax.plot([], [], color=cols[i], lw=1.0, ls="--")[0] for i in range(v.n)] if v.plans is not None else []
        self.goals = [ax.plot([], [], marker="x", color=cols[i], ms=8, mew=2, ls="")[0] for i in range(v.n)]
        self.discs = [ax.add_patch(Circle(p[i, 0], v.r_min / 2, color=cols[i], alpha=0.55)) for i in range(v.n)]
        self.heads = [ax.plot([], [], color="k", lw=1.2)[0] for i in range(v.n)] if v.heading is not None else []
        self.dmin, _ = v.separations()

    def draw(self, k: int) -> list:
        v, p = self.v, self.xy
        for i in range(v.n):
            self.trails[i].set_data(p[i, : k + 1, 0], p[i, : k + 1, 1])
            if self.plans:
                self.plans[i].set_data(v.plans[k, i, :, 0], v.plans[k, i, :, 1])
            g = v.goals[k, i]
            self.goals[i].set_data([g[0]], [g[1]])
            self.discs[i].center = (p[i, k, 0], p[i, k, 1])
            self.discs[i].set_edgecolor("red" if self.dmin[k] < v.r_min else "none")
            if self.heads:
                th, r = v.heading[i, k], v.r_min / 2
                self.heads[i].set_data([p[i, k, 0], p[i, k, 0] + r * np.cos(th)], [p[i, k, 1], p[i, k, 1] + r * np.sin(th)])
        return [*self.trails, *self.plans, *self.goals, *self.discs, *self.heads]


def _legend(ax, v: RunView, **kw) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    h = [Circle((0, 0), 1, color="grey", alpha=0.55, label=f"robot ({v.source}), Ø r_min = {v.r_min:g} m")]
    if v.plans is not None:
        h.append(Line2D([], [], color="grey", ls="--", label="planned horizon" + (" (cmd)" if v.log is not None else "")))
    h.append(Line2D([], [], color="grey", marker="x", ls="", mew=2, label="goal"))
    ax.legend(handles=h, fontsize=7, **kw)


def _frames(S: int, max_frames: int) -> list[int]:
    return [int(k) for k in np.unique(np.linspace(0, S - 1, min(S, max_frames)).round().astype(int))]


def render_gif(v: RunView, out: Path, max_frames: int = 150, dpi: int = 90, progress=None) -> tuple[Path, int]:
    """Write the animation; returns the path and the number of frames. `progress(frames drawn, frames)`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    frames = _frames(len(v.t), max_frames)
    lo, hi = _extent(v)
    aspect = float(np.clip((hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-9), 0.4, 1.6))
    fig, ax = plt.subplots(figsize=(6.0, 6.0 * aspect * 0.85 + 1.9))
    what = ("Receding-horizon run" if v.receding else "Execution of the final plans") + (" (top-down)" if v.is_3d else "")
    scene = _Scene(ax, v, v.title(what), 8)
    label = fig.text(0.02, 0.01, "", va="bottom", fontsize=8, family="monospace")  # under the axes, never over a robot
    _legend(ax, v, loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=3)

    def draw(k: int):
        label.set_text(v.status(k, float(scene.dmin[k])))
        return [*scene.draw(k), label]

    span = float(v.t[frames[-1]] - v.t[frames[0]]) if len(frames) > 1 else 0.0
    fps = max(1, min(20, int(round(len(frames) / span)))) if span > 0 else 1
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tick = None if progress is None else (lambda i, n: progress(i + 1, n))
    anim.save(out, writer=PillowWriter(fps=fps), dpi=dpi, progress_callback=tick)
    plt.close(fig)
    return out, len(frames)


def render_strip(v: RunView, out: Path, k: int = 4, dpi: int = 110) -> Path:
    """k snapshots of the run side by side, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, k, figsize=(3.4 * k, 3.8))
    axes = np.atleast_1d(axes)
    for a, f in zip(axes, _frames(len(v.t), k)):
        _Scene(a, v, f"t = {v.t[f]:.2f} s", 9).draw(f)
    _legend(axes[-1], v, loc="lower right")
    fig.suptitle(v.header, fontsize=9)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
