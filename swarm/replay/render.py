"""An animated GIF of one run: robots (footprint of diameter r_min) moving along what they executed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.render import top_down_axes
from swarm.recorder.log import RunLog
from swarm.replay.plots import RunView, _agent_colors, _title

__all__ = ["render_gif"]


def render_gif(log: RunLog, out: Path, max_frames: int = 120, dpi: int = 100) -> tuple[Path, int]:
    """Write the animation; returns the path and the number of frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    v = RunView(log)
    p = v.p[..., :2]  # drones are drawn from above
    T = p.shape[1]
    frames = np.unique(np.linspace(0, T - 1, min(T, max_frames)).round().astype(int))
    cols = _agent_colors(v.n)
    dmin, _ = v.separations()
    fig, ax = plt.subplots(figsize=(5.6, 5.6))
    allp = np.concatenate([p.reshape(-1, 2), v.goals[:, :2]])
    lo, hi = allp.min(0) - v.r_min, allp.max(0) + v.r_min
    top_down_axes(ax, lo, hi, _title(v, "Execution of the final plans"), 9)
    for i in range(v.n):
        ax.plot(*v.goals[i, :2], marker="x", color=cols[i], ms=7)
        ax.plot(*p[i].T, color=cols[i], lw=0.6, alpha=0.25)
    trails = [ax.plot([], [], color=cols[i], lw=1.5)[0] for i in range(v.n)]
    discs = [ax.add_patch(Circle(p[i, 0], v.r_min / 2, color=cols[i], alpha=0.55)) for i in range(v.n)]
    label = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=9, family="monospace", bbox=dict(facecolor="white", alpha=0.8, lw=0))
    ax.legend(
        handles=[Circle((0, 0), 1, color="grey", alpha=0.55, label=f"robot, diameter r_min = {v.r_min:g} m"), Line2D([], [], color="grey", marker="x", ls="", label="goal")],
        loc="lower right",
        fontsize=7,
    )

    def draw(k: int):
        for i in range(v.n):
            trails[i].set_data(p[i, : k + 1, 0], p[i, : k + 1, 1])
            discs[i].center = (p[i, k, 0], p[i, k, 1])
            close = dmin[k] < v.r_min
            discs[i].set_edgecolor("red" if close else "none")
        label.set_text(f"t = {v.t[k]:5.2f} s\nclosest pair {dmin[k]:.3f} m" + ("  < r_min!" if dmin[k] < v.r_min else ""))
        return [*trails, *discs, label]

    fps = max(1, min(20, int(round(len(frames) / max(v.t[-1] - v.t[0], 1e-9))))) if len(frames) > 1 else 1
    anim = FuncAnimation(fig, draw, frames=list(frames), blit=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(out, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    return out, len(frames)
