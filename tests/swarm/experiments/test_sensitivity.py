"""The sensitivity experiment: its cells, keys that leave every published trial's as it was, runs
shared only where the arithmetic is the same, and its report."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import fisher_exact

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from swarm.core.errors import ConfigError
from swarm.experiments.report import write_report
from swarm.experiments.sensitivity import cell_of, paper_ranking, sensitivity_tables
from swarm.experiments.spec import build_trials, load_spec
from swarm.run import build, inproc
from swarm.run.spec import RecedingHorizon

DOCS = Path(__file__).resolve().parents[3] / "docs"


def test_the_cross_design_moves_one_axis_at_a_time_and_the_grid_both():
    s = load_spec("mpc-sensitivity")
    assert s.cells == [(0.03, 1.0), (0.1, 1.0), (0.3, 1.0), (1.0, 1.0), (0.1, 0.3), (0.1, 3.0)]
    g = dataclasses.replace(s, design="grid")
    assert len(g.cells) == 4 * 2 and (1.0, 3.0) in g.cells
    assert load_spec("mpc-circle").cells == [(0.1, 1.0)] and not load_spec("mpc-circle").sensitivity
    trials = build_trials(s)
    assert len(trials) == 5 * 2 * 6 * 5 and len({t.key for t in trials}) == len(trials)
    t = next(t for t in trials if "rho_base=0.3" in t.key and t.method == "da")
    assert (t.schedule.rho_x, t.schedule.rho_u) == (0.3, pytest.approx(0.003))  # the pair scales together


def test_published_keys_stay_and_only_equal_arithmetic_shares_a_run():
    # the shared cell's trials have the keys of the published filter-off rows (a resume finds them)
    with (DOCS / "experiments/safety/mpc-circle/trials.csv").open() as f:
        published = {r["key"] for r in csv.DictReader(f) if r["safety"] == "off"}
    ref = [t for t in build_trials(load_spec("mpc-sensitivity")) if t.schedule.rho_x == 0.1 and t.schedule.cost_scale == 1.0]
    assert ref and all(t.key in published for t in ref)
    # FC-Opt has no penalty: one run for every rho_base; a cost scale is a run of its own
    fc = [t for t in build_trials(load_spec("mpc-sensitivity")) if t.method == "fc" and t.delay.seed == 0 and t.delay.delay_prob == 0.6]
    assert len(fc) == 6 and len({t.computation_key for t in fc}) == 3
    da = [t for t in build_trials(load_spec("mpc-sensitivity")) if t.method == "da" and t.delay.seed == 0 and t.delay.delay_prob == 0.6]
    assert len({t.computation_key for t in da}) == 6


def test_fc_opt_computes_the_same_at_every_rho_base_and_a_cost_scale_changes_the_plan():
    run = lambda **kw: inproc.run_mpc(RecedingHorizon(scenario="circle", method="fc", delay=DelayConfig(0.6, 2, 0.0, 1), backend="kinematic", time_limit=0.6, safety=SafetyConfig(), **kw))
    a, b, c = run(rho_x=0.03, rho_u=0.0003), run(rho_x=1.0, rho_u=0.01), run(cost_scale=3.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert not np.allclose(a.u, c.u)
    sc = build.build_scenario(RecedingHorizon(cost_scale=3.0))
    base = build.build_scenario(RecedingHorizon())
    assert np.array_equal(sc.q, 3 * base.q) and np.array_equal(sc.r, 3 * base.r) and np.array_equal(sc.qf, 3 * base.qf)


@pytest.mark.parametrize("bad", [{"rho_base": [0.0]}, {"cost_scale": ["x"]}, {"design": "star"}, {"rho_base": [0.1, 0.1]}])
def test_bad_axes_are_refused_naming_the_key(bad, tmp_path):
    import tomllib

    d = tomllib.loads((Path(__file__).resolve().parents[3] / "swarm/experiments/configs/mpc-sensitivity.toml").read_text())
    d.update(bad)
    lines = [f"{k} = {v!r}".replace("'", '"').replace("True", "true") for k, v in d.items()]
    p = tmp_path / "x.toml"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as e:
        load_spec(config=p)
    assert next(iter(bad)) in str(e.value)
    with pytest.raises(ConfigError, match="rho_base"):
        dataclasses.replace(load_spec("trajopt"), rho_base=(0.3,))
    with pytest.raises(ConfigError, match="cost_scale"):
        RecedingHorizon(cost_scale=0.0)


def _rows(spec, success) -> list[dict]:
    """Synthetic rows of every trial of `spec`, success = success(trial)."""
    out = []
    for t in build_trials(spec):
        s = t.schedule
        out.append({"key": t.key, "method": t.method, "delay_prob": t.delay.delay_prob, "max_delay": t.delay.max_delay, "seed": t.delay.seed,
                    "success": int(success(t)), "collisions": 0 if success(t) else 1, "makespan_s": 6.0 + s.rho_x, "mean_primal": 1.0 / s.rho_x,
                    "mean_dual": 0.1, "fallbacks": 0, "wall_s": 1.0, "rho_base": s.rho_x, "cost_scale": s.cost_scale, "safety": "off"})
    return out


def test_the_report_tests_da_against_each_baseline_in_every_cell(tmp_path):
    spec = load_spec("mpc-sensitivity")
    # DA succeeds everywhere; RB only at rho_base 1; the rest never under delay
    rows = _rows(spec, lambda t: t.delay.delay_prob == 0 or t.method == "da" or (t.method == "rb" and t.schedule.rho_x == 1.0))
    text = sensitivity_tables(rows, spec)
    p = fisher_exact([[5, 0], [0, 5]])[1]  # DA 5/5 against a baseline's 0/5
    assert f"0/5 (p={p:.2g})" in text and "| RB | 0/5" in text and "5/5 (p=1)" in text
    assert "yes (5/0/0/0)" not in text and "no (5/0/0/0)" in text  # FP = RB = 0: not DA > FP > RB
    g = {}
    for r in rows:
        g.setdefault((float(r["delay_prob"]), cell_of(r), r["method"]), []).append(r)
    ok = lambda m: 5 if m in ("da",) else (3 if m == "fp" else (1 if m == "rb" else 0))
    g2 = {k: [dict(r, success=int(i < ok(k[2]))) for i, r in enumerate(v)] for k, v in g.items()}
    assert paper_ranking(g2, 0.6, (0.1, 1.0)).startswith("yes (5/3/1/0)")
    rep = write_report(rows, spec, tmp_path).read_text()
    assert "## Sensitivity over the shared parameters" in rep and (tmp_path / "sensitivity_p0.6.png").is_file()
    assert f"{len(rows)} of {len(rows)} trials" in rep


def test_reuse_copies_the_rows_of_equal_trials_once_and_fills_the_new_columns(tmp_path):
    from swarm.experiments.runner import reuse_rows
    from swarm.experiments.trials import RECEDING_FIELDS, read_rows

    trials = build_trials(load_spec("mpc-sensitivity"))
    ref = next(t for t in trials if t.method == "rb" and t.delay.delay_prob == 0.6 and t.delay.seed == 2 and t.schedule.rho_x == 0.1 and t.schedule.cost_scale == 1.0)
    src = tmp_path / "old.csv"
    old_fields = RECEDING_FIELDS[: RECEDING_FIELDS.index("rho_base")]  # a file from before the cell columns
    with src.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=old_fields)
        w.writeheader()
        w.writerow({k: "" for k in old_fields} | {"key": ref.key, "method": "rb", "delay_prob": 0.6, "max_delay": 2, "seed": 2, "success": 1, "wall_s": 30.5})
        w.writerow({k: "" for k in old_fields} | {"key": "circle|rb|0.6|2|99|kinematic|piqp", "method": "rb", "success": 0})  # not a trial here
    out = tmp_path / "new" / "trials.csv"
    assert reuse_rows(out, [src], trials, RECEDING_FIELDS) == 1
    assert reuse_rows(out, [src], trials, RECEDING_FIELDS) == 0  # already there: not twice
    (row,) = read_rows(out)
    assert row["key"] == ref.key and row["success"] == 1 and row["wall_s"] == 30.5 and (row["rho_base"], row["cost_scale"]) == (0.1, 1.0)
