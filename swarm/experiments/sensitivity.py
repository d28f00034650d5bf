"""The report of a sensitivity experiment: the same methods over shared-parameter cells
(rho_base, cost scale; `ExperimentSpec.cells`), one table per delay probability with a column
per cell, Fisher's test of DA-ADMM against each baseline in every cell, and a figure per
delay probability (success against rho_base, a line per method)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm.experiments.spec import ExperimentSpec
from swarm.experiments.stats import fisher_p, stars
from swarm.run.spec import RecedingHorizon

__all__ = ["cell_of", "is_reference", "paper_ranking", "sensitivity_figures", "sensitivity_tables"]

_REF = RecedingHorizon()


def _num(v, default: float) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return default
    return default if f != f else f


def cell_of(row: dict) -> tuple[float, float]:
    """(rho_base, cost scale) of a row; a row from before these columns has the shared values."""
    return _num(row.get("rho_base"), _REF.rho_x), _num(row.get("cost_scale"), _REF.cost_scale)


def is_reference(row: dict) -> bool:
    """The row was run at the shared parameters (the published tables' cell)."""
    return cell_of(row) == (_REF.rho_x, _REF.cost_scale)


def cell_name(cell: tuple[float, float]) -> str:
    r, c = cell
    return f"ρ={r:g}" + ("" if c == _REF.cost_scale else f", cost×{c:g}")


def _groups(rows: list[dict]) -> dict:
    g: dict = {}
    for r in rows:
        g.setdefault((float(r["delay_prob"]), cell_of(r), r["method"]), []).append(r)
    return g


def _successes(c: list[dict]) -> int:
    return sum(int(r["success"]) for r in c)


def paper_ranking(g: dict, p: float, cell) -> str:
    """Whether the paper's ranking under delay holds in a cell: successes DA > FP > RB, FC-Opt
    below DA. 'yes', 'no' (with the counts), or '—' when a method is missing."""
    n = {m: g.get((p, cell, m)) for m in ("da", "fp", "rb", "fc")}
    if any(v is None for v in n.values()):
        return "—"
    s = {m: _successes(v) for m, v in n.items()}
    ok = s["da"] > s["fp"] > s["rb"] and s["fc"] < s["da"]
    return ("yes" if ok else "no") + f" ({s['da']}/{s['fp']}/{s['rb']}/{s['fc']})"


def sensitivity_tables(rows: list[dict], spec: ExperimentSpec) -> str:
    g = _groups(rows)
    cells = spec.cells
    head = "| method | " + " | ".join(cell_name(c) for c in cells) + " |"
    rule = "|---" * (len(cells) + 1) + "|"
    out = ["\n## Sensitivity over the shared parameters\n",
           "Cells: " + "; ".join(cell_name(c) for c in cells) + f" (ρ_base scales the penalty pair, rho_u = ρ_base × {_REF.rho_u / _REF.rho_x:g}; "
           "cost× scales the scenario's weights q, r, qf); every method at every cell, nothing per method."]
    for p in spec.delay_prob:
        out += [f"\n### P = {p}\n", "**Success** (x/n; Fisher's exact two-sided p vs DA-ADMM in the same cell, * p<0.05)\n", head, rule]
        for m in spec.methods:
            cs = []
            for c in cells:
                rs = g.get((p, c, m), [])
                if not rs:
                    cs.append("—")
                    continue
                s, ref = _successes(rs), g.get((p, c, "da"), [])
                if m != "da" and ref:
                    pv = fisher_p(s, len(rs), _successes(ref), len(ref))
                    cs.append(f"{s}/{len(rs)} (p={pv:.2g}){stars(pv)}")
                else:
                    cs.append(f"{s}/{len(rs)}")
            out.append(f"| {m.upper()} | " + " | ".join(cs) + " |")
        for col, name, agg in (("makespan_s", "makespan of successful trials (s, mean ± sd)", "mean"), ("mean_primal", "mean primal residual per step (m, median over trials)", "median")):
            out += [f"\n**{name}**\n", head, rule]
            for m in spec.methods:
                cs = []
                for c in cells:
                    rs = [r for r in g.get((p, c, m), []) if (r["success"] or agg == "median")]
                    v = [float(r[col]) for r in rs if r.get(col) not in (None, "") and float(r[col]) == float(r[col])]
                    cs.append("—" if not v else (f"{np.mean(v):.2f} ± {np.std(v):.2f}" if agg == "mean" else f"{np.median(v):.3g}"))
                out.append(f"| {m.upper()} | " + " | ".join(cs) + " |")
        if p > 0:
            out += ["\n**The paper's ranking** (successes DA > FP > RB and FC-Opt below DA; counts DA/FP/RB/FC)\n",
                    "| " + " | ".join(cell_name(c) for c in cells) + " |", "|---" * len(cells) + "|",
                    "| " + " | ".join(paper_ranking(g, p, c) for c in cells) + " |"]
    return "\n".join(out)


def sensitivity_figures(rows: list[dict], spec: ExperimentSpec, out: Path) -> list[Path]:
    """One figure per delay probability: success rate against rho_base (the cells at the shared
    cost scale), a line per method; the other cost scales as markers at rho_base's shared value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = _groups(rows)
    rhos = sorted({r for r, c in spec.cells if c == _REF.cost_scale})
    others = [(r, c) for r, c in spec.cells if c != _REF.cost_scale]
    figs = []
    for p in spec.delay_prob:
        fig, ax = plt.subplots(figsize=(6, 4))
        for k, m in enumerate(spec.methods):
            pts = [(r, _successes(g[(p, (r, _REF.cost_scale), m)]) / len(g[(p, (r, _REF.cost_scale), m)])) for r in rhos if g.get((p, (r, _REF.cost_scale), m))]
            color = f"C{k}"
            if pts:
                ax.plot(*zip(*pts), "o-", color=color, label=m.upper(), alpha=0.85)
            for r, c in others:
                rs = g.get((p, (r, c), m))
                if rs:
                    ax.plot([r], [_successes(rs) / len(rs)], "v" if c < _REF.cost_scale else "^", color=color, alpha=0.6)
        ax.set_xscale("log")
        ax.set_xlabel("ρ_base (log)")
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.05, 1.05)
        extra = ", ".join(f"{'▼' if c < _REF.cost_scale else '▲'} cost×{c:g}" for _, c in others)
        ax.set_title(f"{spec.name}: P = {p}" + (f" ({extra} at ρ={_REF.rho_x:g})" if extra else ""), fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"sensitivity_p{p:g}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        figs.append(path)
    return figs
