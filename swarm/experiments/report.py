"""An experiment's report from its trials.csv alone: the paper's table layout, stated tests,
box plots with significance marks, and the delay-trend plots of the paper's Fig. 3."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.scenarios.mpc import make_scenario
from swarm.experiments.sensitivity import is_reference, sensitivity_figures, sensitivity_tables
from swarm.experiments.spec import ExperimentSpec, build_trials
from swarm.experiments.stats import fisher_p, mannwhitney_p, stars

__all__ = ["METRICS", "label_of", "write_report"]

# (column, label, unit) per kind: the quality metric first
METRICS = {
    "trajopt": [("cost", "cost of successful trials", ""), ("final_primal", "final primal residual", "m"), ("final_dual", "final dual residual", ""), ("final_disagreement", "final disagreement", "m")],
    "mpc": [("makespan_s", "makespan of successful trials", "s"), ("mean_primal", "mean primal residual per step", "m"), ("mean_dual", "mean dual residual per step", ""), ("fallbacks", "fallback steps", "")],
}


def task_tables(spec: ExperimentSpec) -> list[tuple[str, str, str]]:
    """Tables only (no box plot) of the columns the scenario's task logic counts (its `report`)."""
    if spec.kind != "mpc":
        return []
    return list(make_scenario(spec.scenario, 2, 0).task_logic().report)


def _positive(row: dict, col: str) -> bool:
    v = row.get(col)
    return v not in (None, "") and float(v) == float(v) and float(v) > 0


def failure_mode(row: dict) -> str:
    """How an MPC trial failed: a collision, else a deadlocked robot (the scenario's, or held by
    the safety filter), else the time limit."""
    if _positive(row, "collisions"):
        return "collision"
    if _positive(row, "deadlocks") or _positive(row, "safety_deadlocks"):
        return "deadlock"
    return "time limit"


def label_of(row: dict, spec: ExperimentSpec) -> str:
    m = row["method"]
    if spec.kind == "trajopt" and len(spec.global_update) > 1 and m not in ("fc", "central"):
        return f"{m}/{row['global_update']}"
    return m


def _labels(spec: ExperimentSpec) -> list[str]:
    out = []
    for m in spec.methods:
        if spec.kind == "trajopt" and len(spec.global_update) > 1 and m not in ("fc", "central"):
            out += [f"{m}/{g}" for g in spec.global_update]
        else:
            out.append(m)
    return out


def _split(label: str) -> tuple[str, str | None]:
    """(method, global update or None) of a label from `_labels`."""
    m, _, upd = label.partition("/")
    return m, upd or None


def _ref(label: str) -> str:
    """The DA-ADMM entry a baseline is tested against (same global update)."""
    return "da/" + label.split("/", 1)[1] if "/" in label else "da"


def _vals(rows, col, success_only):
    return [float(r[col]) for r in rows if (r["success"] or not success_only) and r.get(col) not in (None, "") and float(r[col]) == float(r[col])]


def _cell(rows: list[dict], spec: ExperimentSpec):
    groups: dict = {}
    for r in rows:
        groups.setdefault((int(r["max_delay"]), float(r["delay_prob"]), label_of(r, spec)), []).append(r)
    return groups


def tables(rows: list[dict], spec: ExperimentSpec) -> str:
    g = _cell(rows, spec)
    qual, qlabel, qunit = METRICS[spec.kind][0]
    out = []
    for d in spec.max_delay:
        out.append(f"\n### max delay {d}\n")
        head = "| method | " + " | ".join(f"P={p}" for p in spec.delay_prob) + " |"
        out += ["**Success** (x/n; Fisher's exact two-sided p vs DA-ADMM, * p<0.05)\n", head, "|---" * (len(spec.delay_prob) + 1) + "|"]
        for lab in _labels(spec):
            cells = []
            for p in spec.delay_prob:
                c = g.get((d, p, lab), [])
                if not c:
                    cells.append("—")
                    continue
                s = sum(int(r["success"]) for r in c)
                ref = g.get((d, p, _ref(lab)), [])
                if lab != _ref(lab) and ref:
                    pv = fisher_p(s, len(c), sum(int(r["success"]) for r in ref), len(ref))
                    cells.append(f"{s}/{len(c)} (p={pv:.2g}){stars(pv)}")
                else:
                    cells.append(f"{s}/{len(c)}")
            out.append(f"| {lab.upper()} | " + " | ".join(cells) + " |")
        zero = 0.0 in spec.delay_prob
        out += [f"\n**{qlabel}** ({qunit or 'no unit'}; mean ± sd of successes" + ("; % change vs the method's P=0" if zero else "") + "; Mann-Whitney U two-sided vs DA-ADMM, * p<0.05)\n", head, "|---" * (len(spec.delay_prob) + 1) + "|"]
        for lab in _labels(spec):
            base = _vals(g.get((d, 0.0, lab), []), qual, True)
            cells = []
            for p in spec.delay_prob:
                v = _vals(g.get((d, p, lab), []), qual, True)
                if not v:
                    cells.append("—")
                    continue
                txt = f"{np.mean(v):.2f} ± {np.std(v):.2f}"
                if zero and p != 0.0 and base:
                    txt += f" ({100 * (np.mean(v) / np.mean(base) - 1):+.1f}%)"
                ref = _vals(g.get((d, p, _ref(lab)), []), qual, True)
                if lab != _ref(lab) and ref:
                    txt += stars(mannwhitney_p(v, ref))
                cells.append(txt)
            out.append(f"| {lab.upper()} | " + " | ".join(cells) + " |")
        for col, name, unit in METRICS[spec.kind][1:] + task_tables(spec):
            out += [f"\n**{name}** (median over all trials{', ' + unit if unit else ''})\n", head, "|---" * (len(spec.delay_prob) + 1) + "|"]
            for lab in _labels(spec):
                cells = []
                for p in spec.delay_prob:
                    v = _vals(g.get((d, p, lab), []), col, False)
                    cells.append(f"{np.median(v):.3g}" if v else "—")
                out.append(f"| {lab.upper()} | " + " | ".join(cells) + " |")
        if spec.kind == "mpc":
            out += ["\n**failures by mode** (collision / deadlock / time limit)\n", head, "|---" * (len(spec.delay_prob) + 1) + "|"]
            for lab in _labels(spec):
                cells = []
                for p in spec.delay_prob:
                    modes = [failure_mode(r) for r in g.get((d, p, lab), []) if not r["success"]]
                    cells.append(" / ".join(str(modes.count(m)) for m in ("collision", "deadlock", "time limit")))
                out.append(f"| {lab.upper()} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def _colors(labels):
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return {lab: cmap(i % 10) for i, lab in enumerate(labels)}


def box_plots(rows: list[dict], spec: ExperimentSpec, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = _cell(rows, spec)
    labels = _labels(spec)
    mcol = _colors(spec.methods)  # one colour per method; a hatch marks the second global update
    hatch = {lab: ("//" if _split(lab)[1] not in (None, spec.global_update[0]) else "") for lab in labels}
    colour = {lab: mcol[_split(lab)[0]] for lab in labels}
    paths = []
    for col, name, unit in METRICS[spec.kind]:
        success_only = col in ("cost", "makespan_s")
        fig, axes = plt.subplots(1, len(spec.max_delay), figsize=(max(6, 1.2 * len(spec.delay_prob) * len(labels) / 2) * len(spec.max_delay) / 1.5, 4.2), squeeze=False)
        for ax, d in zip(axes[0], spec.max_delay):
            w = 0.8 / len(labels)
            top = []
            for gi, p in enumerate(spec.delay_prob):
                for li, lab in enumerate(labels):
                    v = _vals(g.get((d, p, lab), []), col, success_only)
                    if not v:
                        continue
                    x = gi + (li - (len(labels) - 1) / 2) * w
                    bp = ax.boxplot([v], positions=[x], widths=w * 0.9, patch_artist=True, showfliers=True, manage_ticks=False)
                    for b in bp["boxes"]:
                        b.set_facecolor(colour[lab])
                        b.set_alpha(0.7)
                        b.set_hatch(hatch[lab])
                    for m in bp["medians"]:
                        m.set_color("black")
                    ref = _vals(g.get((d, p, _ref(lab)), []), col, success_only)
                    if lab != _ref(lab) and ref:
                        s = stars(mannwhitney_p(v, ref))
                        if s:
                            top.append((x, max(v), s))
            if top:
                span = ax.get_ylim()[1] - ax.get_ylim()[0]
                for x, y, s in top:
                    ax.text(x, y + 0.02 * span, s, ha="center", va="bottom", fontsize=9, color="black")
            ax.set_xticks(range(len(spec.delay_prob)), [f"{p:g}" for p in spec.delay_prob])
            ax.set_xlabel("delay probability P_delay")
            ax.set_ylabel(f"{name}" + (f" [{unit}]" if unit else ""))
            ax.set_title(f"max delay {d} iterations", fontsize=9)
            ax.grid(axis="y", alpha=0.3)
        handles = [plt.Rectangle((0, 0), 1, 1, facecolor=colour[lab], alpha=0.7, hatch=hatch[lab], edgecolor="black") for lab in labels]
        ncol = min(len(labels), 10)
        fig.legend(handles, [lab.upper() for lab in labels], loc="lower center", ncol=ncol, fontsize=7, frameon=False)
        fig.suptitle(f"{spec.name}: {name}\n* p<0.05, ** p<0.01, *** p<0.001 vs DA-ADMM (Mann-Whitney U)", fontsize=9)
        fig.tight_layout(rect=(0, 0.07 + 0.04 * ((len(labels) - 1) // ncol), 1, 1))
        p = out / f"box_{col}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def trend_plot(rows: list[dict], spec: ExperimentSpec, out: Path) -> Path:
    """The paper's Fig. 3: (a) success rate and (b) quality of successes against P_delay."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = _cell(rows, spec)
    labels = _labels(spec)
    # one colour and marker per method; the line style tells the global update and d_max apart
    mcol = _colors(spec.methods)
    markers = dict(zip(spec.methods, "osD^vPX*"))
    qual, qlabel, qunit = METRICS[spec.kind][0]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.6), sharex=True)  # (b) keeps the P axis when few conditions have successes
    styles = ["-", "--", ":", "-."]
    # lines that coincide (several methods at 100 %) are set a little apart along P
    step = 0.01 * (max(spec.delay_prob) - min(spec.delay_prob) or 1.0)
    for di, d in enumerate(spec.max_delay):
        for li, lab in enumerate(labels):
            m, upd = _split(lab)
            ls = styles[((spec.global_update.index(upd) if upd else 0) * len(spec.max_delay) + di) % 4]
            ps, rate, q = [], [], []
            for p in spec.delay_prob:
                c = g.get((d, p, lab), [])
                if not c:
                    continue
                ps.append(p + (li - (len(labels) - 1) / 2) * step)
                rate.append(100 * np.mean([int(r["success"]) for r in c]))
                v = _vals(c, qual, True)
                q.append(np.mean(v) if v else np.nan)
            if ps:
                name = lab.upper() + (f", d_max={d}" if len(spec.max_delay) > 1 else "")
                kw = dict(linestyle=ls, marker=markers.get(m, "o"), markersize=5, color=mcol[m], label=name)
                a.plot(ps, rate, **kw)
                b.plot(ps, q, **kw)
    a.set_xlabel("delay probability P_delay")
    a.set_ylabel("success rate [%]")
    a.set_ylim(-5, 105)
    a.set_title("(a) success rate", fontsize=9)
    b.set_xlabel("delay probability P_delay")
    b.set_ylabel(qlabel + (f" [{qunit}]" if qunit else ""))
    b.set_title(f"(b) {qlabel}", fontsize=9)
    for ax in (a, b):
        ax.grid(alpha=0.3)
    handles, names = a.get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(len(names), 6), fontsize=7, frameon=False, handlelength=3.5)
    dm = f" (d_max={spec.max_delay[0]})" if len(spec.max_delay) == 1 else ""
    fig.suptitle(f"{spec.name}: trends with delay{dm}", fontsize=10)
    fig.tight_layout(rect=(0, 0.06 + 0.035 * ((len(names) - 1) // 6), 1, 1))
    p = out / "trend.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def safety_of(row: dict) -> str:
    """A row's safety mode; rows of files written before the filter existed ran without it."""
    v = row.get("safety")
    return v if v in ("on", "off") else "off"


def safety_table(rows: list[dict], spec: ExperimentSpec) -> str:
    """The filter's effect, off beside on, per method and condition: successes, collisions,
    deadlocks, and the median interventions per trial (commands changed or braked)."""
    g: dict = {}
    for r in rows:
        g.setdefault((int(r["max_delay"]), float(r["delay_prob"]), label_of(r, spec), safety_of(r)), []).append(r)
    out = ["\n## The safety filter, off beside on\n",
           "Per cell: successes / collisions / deadlocks of the trials without the filter → with it; then the median interventions per trial with it (robot-steps whose command the filter changed).\n"]
    for d in spec.max_delay:
        head = "| method | " + " | ".join(f"P={p}" for p in spec.delay_prob) + " |"
        out += [f"\n### max delay {d}\n", head, "|---" * (len(spec.delay_prob) + 1) + "|"]
        for lab in _labels(spec):
            cells = []
            for p in spec.delay_prob:
                off, on = g.get((d, p, lab, "off"), []), g.get((d, p, lab, "on"), [])

                def tri(c):
                    return f"{sum(int(r['success']) for r in c)}/{sum(int(float(r['collisions']) > 0) for r in c)}/{sum(int(failure_mode(r) == 'deadlock' and not r['success']) for r in c)}"

                iv = _vals(on, "interventions", False)
                cells.append(f"{tri(off) if off else '—'} → {tri(on) if on else '—'}" + (f"; {np.median(iv):.0f}" if iv else "") + f" (n={len(off)}/{len(on)})")
            out.append(f"| {lab.upper()} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def compute_time(rows: list[dict], trials: list) -> str:
    """The trials' own wall times, each computation counted once (merged rows share one run)."""
    ck = {t.key: getattr(t, "computation_key", t.key) for t in trials}
    runs: dict[str, float] = {}
    for r in rows:
        runs.setdefault(ck.get(r["key"], r["key"]), float(r["wall_s"]))
    total = sum(v for v in runs.values() if v == v)
    return (
        f"The {len(runs)} runs behind these rows took {total / 3600:.2f} h of wall time summed over trials "
        "(each trial timed on its own worker; with W workers busy the sweep's elapsed time is about the sum / W)."
    )


def write_report(rows: list[dict], spec: ExperimentSpec, out: Path, wall_s: float | None = None) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    both = rows
    if len(spec.safety) > 1:  # the paper's tables and figures are of the methods as they are
        rows = [r for r in rows if safety_of(r) == "off"]
    every = rows
    if spec.sensitivity:  # the paper's layout for the shared cell; the cells side by side below
        rows = [r for r in rows if is_reference(r)]
    figs = box_plots(rows, spec, out) + [trend_plot(rows, spec, out)] if rows else []
    figs += sensitivity_figures(every, spec, out) if spec.sensitivity and every else []

    trials = build_trials(spec)
    if len(spec.safety) > 1:  # as many expected as the rows shown: the trials without the filter
        trials = [t for t in trials if not (t.receding and t.schedule.safety.enabled)]
    n_expected = len(trials)
    text = [
        f"# Experiment `{spec.name}`\n",
        f"{len(every)} of {n_expected} trials in trials.csv" + (f"; this invocation took {wall_s:.0f} s" if wall_s is not None else "") + ".",
        compute_time(every, trials),
        f"Kind {spec.kind}" + (f", scenario {spec.scenario}" if spec.kind == "mpc" else f", N={spec.agents}, {spec.iterations} ADMM iterations") + f", seeds {spec.seed0}..{spec.seed0 + spec.trials - 1}.",
        "Tests: Fisher's exact test (two-sided) for success counts, Mann-Whitney U (two-sided) for continuous metrics, each baseline against DA-ADMM in the same condition; * p<0.05, ** p<0.01, *** p<0.001.",
        *(["\nThe tables below are of the shared cell (ρ_base 0.1, cost×1), in the paper's layout; the section after them puts every cell side by side."] if spec.sensitivity else []),
        tables(rows, spec) if rows else "\n(no trials yet)",
        *([sensitivity_tables(every, spec)] if spec.sensitivity and every else []),
        *([f"\nSafety filter: {', '.join(spec.safety)}" + ("; the tables above and the figures are of the trials without it (safety-on/report.md has the same for the trials with it)." if len(spec.safety) > 1 else ".")] if spec.kind == "mpc" else []),
        *([safety_table(both, spec)] if spec.kind == "mpc" and "on" in spec.safety and both else []),
        "\n## Figures\n",
        *[f"![{f.stem}]({f.name})" for f in figs],
    ]
    p = out / "report.md"
    p.write_text("\n".join(text) + "\n")
    return p
