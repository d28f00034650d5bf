"""`swarm experiment`: configs, the stated tests against independent computations, reports, resume."""

from __future__ import annotations

import csv
import itertools
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig
from swarm.cli import main
from swarm.core.errors import ConfigError
from swarm.experiments.report import tables
from swarm.experiments.spec import ExperimentSpec, build_trials, builtin_names, load_spec
from swarm.experiments.stats import fisher_p, mannwhitney_p, stars


def _fisher_two_sided(a: int, b: int, c: int, d: int) -> float:
    """Sum of the hypergeometric probabilities of the tables no more likely than the observed one."""
    r1, c1, n = a + b, a + c, a + b + c + d
    prob = lambda x: math.comb(r1, x) * math.comb(n - r1, c1 - x) / math.comb(n, c1)
    p0 = prob(a)
    lo, hi = max(0, c1 - (n - r1)), min(r1, c1)
    return sum(prob(x) for x in range(lo, hi + 1) if prob(x) <= p0 * (1 + 1e-7))


def _mwu_exact(x, y) -> float:
    """Exact two-sided p of U by enumerating every split of the pooled sample (no ties)."""
    pooled = list(x) + list(y)
    u_obs = sum(a > b for a in x for b in y)
    us = []
    for idx in itertools.combinations(range(len(pooled)), len(x)):
        xs = [pooled[i] for i in idx]
        ys = [pooled[i] for i in range(len(pooled)) if i not in idx]
        us.append(sum(a > b for a in xs for b in ys))
    us = np.array(us)
    return min(1.0, 2 * min(np.mean(us <= u_obs), np.mean(us >= u_obs)))


@pytest.mark.parametrize("table", [(3, 1, 1, 3), (7, 17, 15, 5), (20, 0, 12, 8), (10, 10, 10, 10)])
def test_fisher_matches_the_hypergeometric_sum(table):
    a, b, c, d = table
    assert fisher_p(a, a + b, c, c + d) == pytest.approx(_fisher_two_sided(a, b, c, d), rel=1e-9)
    assert fisher_p(3, 4, 1, 4) == pytest.approx(0.4857142857, rel=1e-8)  # the tea-tasting lady


def test_mann_whitney_matches_exact_enumeration():
    rng = np.random.default_rng(3)
    for shift in (0.0, 0.8, 3.0):
        x = rng.normal(size=5) + shift
        y = rng.normal(size=6)
        assert mannwhitney_p(x, y) == pytest.approx(_mwu_exact(x, y), rel=1e-9)
    assert math.isnan(mannwhitney_p([], [1.0]))
    assert stars(0.04) == "*" and stars(0.004) == "**" and stars(0.0004) == "***" and stars(0.2) == ""


def test_builtin_configs_give_the_paper_grids():
    assert builtin_names() == ["drones", "mpc-circle", "mpc-circle-fc", "mpc-sensitivity", "trajopt", "trajopt-updates", "warehouse"]
    u = load_spec("trajopt-updates")  # issue #2's grid: 4 ADMM methods x 2 updates + fc + central
    assert len(build_trials(u)) == (4 * 2 + 2) * 4 * 20 and u.max_delay == (2,)
    t = load_spec("trajopt")
    assert t.delay_prob == (0.0, 0.2, 0.4, 0.6, 0.8) and t.max_delay == (1, 2) and t.trials == 20
    assert len(build_trials(t)) == 6 * 5 * 2 * 20  # five distributed methods and the centralised reference
    assert len(build_trials(load_spec("mpc-circle"))) == 5 * 3 * 10
    assert len({tr.key for tr in build_trials(t)}) == len(build_trials(t))


def test_bad_configs_name_the_value(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name="x"\nkind="trajopt"\nmethods=["da","zz"]\ndelay_prob=[0.0]\n')
    with pytest.raises(ConfigError, match="zz"):
        load_spec(config=bad)
    bad.write_text('name="x"\nkind="trajopt"\nmethods=["da"]\ndelay_prob=[1.5]\n')
    with pytest.raises(ConfigError, match="1.5"):
        load_spec(config=bad)
    bad.write_text('name="x"\nkind="trajopt"\nmethods=["da"]\ndelay_prob=[0.0]\ncolour="red"\n')
    with pytest.raises(ConfigError, match="colour"):
        load_spec(config=bad)
    with pytest.raises(ConfigError, match="experiment"):
        load_spec("nope")
    assert main(["experiment", "nope"]) == 2


def test_report_marks_a_significant_difference():
    spec = ExperimentSpec("t", "trajopt", ("da", "fp"), (0.0,), (2,), trials=10)
    rows = []
    for s in range(10):
        rows.append({"method": "da", "global_update": "full", "delay_prob": 0.0, "max_delay": 2, "success": 1, "cost": 10.0 + 0.01 * s, "final_primal": 0.1, "final_dual": 0.1, "final_disagreement": 0.0})
        rows.append({"method": "fp", "global_update": "full", "delay_prob": 0.0, "max_delay": 2, "success": int(s < 2), "cost": 20.0 + 0.01 * s, "final_primal": 0.1, "final_dual": 0.1, "final_disagreement": 0.0})
    md = tables(rows, spec)
    p = _fisher_two_sided(10, 0, 2, 8)
    assert f"2/10 (p={p:.2g})**" in md
    # Mann-Whitney on 10 vs 2 successful costs, all DA lower: p < 0.05
    assert "20.00 ± 0.00*" in md or "20.01 ± 0.01*" in md or "20.00 ± 0.01*" in md


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _start_sweep(tmp_path: Path, toml: str, workers: int):
    """`swarm experiment --config` on `toml` as a subprocess in a new session (a signal sent to it
    reaches the parent only, as `kill PID` would); returns (the process, its command, env, trials.csv)."""
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(toml)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "swarm.cli", "experiment", "--config", str(cfg), "--workers", str(workers), "--out", str(out)]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True)
    return proc, cmd, env, out / "trials.csv"


def _wait_for_rows(csv_path: Path, n: int, timeout: float = 120.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline and not (csv_path.exists() and len(_rows(csv_path)) >= n):
        time.sleep(0.05)


def test_an_interrupted_sweep_resumes_where_it_stopped(tmp_path):
    proc, cmd, env, csv_path = _start_sweep(
        tmp_path, 'name="small"\nkind="trajopt"\nmethods=["da","fp"]\ndelay_prob=[0.0,0.5]\nmax_delay=[1]\ntrials=4\nagents=4\niterations=8\n', workers=1
    )
    out = csv_path.parent
    _wait_for_rows(csv_path, 3)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = _rows(csv_path)
    assert 3 <= len(first) < 16, "the run must be cut before its end"
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = _rows(csv_path)
    keys = [row["key"] for row in rows]
    assert len(rows) == 16 and len(set(keys)) == 16
    assert rows[: len(first)] == first  # what was done is kept, not redone
    assert f"{16 - len(first)} run now" in r.stdout
    assert (out / "report.md").exists() and (out / "trend.png").exists()


def _children(pid: int) -> set[int]:
    """Every descendant of `pid` (from /proc), so the test sees the pool's workers."""
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigterm_on_the_sweep_stops_its_workers_and_keeps_its_rows(tmp_path):
    """`kill PID` of a parallel sweep: the parent exits, its pool's workers with it (no orphan keeps
    computing), and every row written so far stays (complete, no duplicates)."""
    proc, _, _, csv_path = _start_sweep(
        tmp_path, 'name="two"\nkind="trajopt"\nmethods=["da"]\ndelay_prob=[0.5]\nmax_delay=[2]\ntrials=40\nagents=4\niterations=8\n', workers=2
    )
    workers: set[int] = set()
    try:
        _wait_for_rows(csv_path, 2)
        workers = _children(proc.pid)
        assert len(workers) >= 2, "the pool must be running when the signal comes"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 128 + signal.SIGTERM
        deadline = time.time() + 10
        while time.time() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.05)
        assert not [w for w in workers if _alive(w)], "workers outlived the sweep"
    finally:  # whatever failed above, leave no process behind
        leftover = [w for w in workers if _alive(w)] + ([proc.pid] if proc.poll() is None else [])
        for pid in leftover:
            os.kill(pid, signal.SIGKILL)
    rows = _rows(csv_path)
    assert 2 <= len(rows) < 40 and len({r["key"] for r in rows}) == len(rows)


@pytest.mark.parametrize("scenario,n", [("circle", 8), ("warehouse", 8), ("drones", 10)])
def test_an_mpc_trial_over_zenoh_runs_the_scenarios_team(tmp_path, monkeypatch, scenario, n):
    """An MPC experiment trial leaves the team size to its scenario (n_agents None, as run_mpc
    takes it); the `swarm up` tree it becomes must spawn that many agents, not fail on None."""
    import swarm.experiments.zenoh_trials as zt
    from swarm.experiments.trials import Trial, run_trial
    from swarm.run.spec import RecedingHorizon

    seen = {}

    def fake_run_up(cfg):
        seen["cfg"] = cfg
        raise RuntimeError("stop here")

    monkeypatch.setattr(zt, "run_up", fake_run_up)
    t = Trial(RecedingHorizon(scenario=scenario, method="da", delay=DelayConfig(0.6, 2, 0.0, 1), backend="kinematic", safety=SafetyConfig()), zenoh=zt.ZenohOptions(root=tmp_path))
    with pytest.raises(RuntimeError, match="stop here"):
        run_trial(t)
    cfg = seen["cfg"]
    assert cfg.agents == n and cfg.schedule.n_agents == n and cfg.n_expected == n
    assert cfg.schedule.scenario == scenario and cfg.schedule.delay.delay_prob == 0.6 and cfg.schedule.delay.seed == 1


def test_zenoh_transport_reproduces_the_in_process_trials(tmp_path):
    """`--transport zenoh`: each trial a real `swarm up` tree (processes, proxy, recorder); with every
    deadline met the delayed multi-process results are the engine's, trial by trial."""
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('name = "tiny"\nkind = "trajopt"\nmethods = ["da", "lb"]\ndelay_prob = [0.4]\nmax_delay = [2]\ntrials = 1\nseed0 = 3\nagents = 3\niterations = 4\n')
    zo, io = tmp_path / "z", tmp_path / "i"
    assert main(["experiment", "--config", str(cfg), "--out", str(io), "--workers", "1"]) == 0
    assert main(["experiment", "--config", str(cfg), "--out", str(zo), "--transport", "zenoh", "--period-ms", "700"]) == 0
    read = lambda d: {r["key"]: r for r in csv.DictReader((d / "trials.csv").open())}
    zr, ir = read(zo), read(io)
    assert sorted(zr) == sorted(k + "|zenoh" for k in ir)
    for k, r in ir.items():
        z = zr[k + "|zenoh"]
        assert z["success"] == r["success"]
        for f in ("cost", "final_primal", "final_dual", "min_separation", "staleness_mean"):
            assert float(z[f]) == pytest.approx(float(r[f]), abs=1e-6), f
        run = zo / "runs" / (k + "|zenoh").replace("|", "_").replace(".", "_")
        assert (run / "run.mcap").stat().st_size > 0 and (run / "summary.json").exists()
    with pytest.raises(ConfigError, match="central"):
        build_trials(ExperimentSpec("x", "trajopt", ("central",), (0.0,)), zenoh=object())
    assert main(["experiment", "--config", str(cfg), "--out", str(zo), "--period-ms", "700"]) == 2  # a clock for the engine: refused


_TIMING = ("key", "method", "max_delay", "wall_s", "solve_ms_median")


def test_trials_sharing_a_computation_key_give_identical_rows():
    """The runner runs one trial per computation key: each must equal what its own run gives."""
    from dataclasses import replace

    from swarm.experiments.trials import run_trial

    spec = ExperimentSpec(name="eq", kind="trajopt", methods=("da", "lb", "fp", "rb"), delay_prob=(0.0, 0.5), max_delay=(1, 2), trials=1, agents=3, iterations=6)
    trials = build_trials(spec)
    groups: dict[str, list] = {}
    for t in trials:
        groups.setdefault(t.computation_key, []).append(t)
    merged = [g for g in groups.values() if len(g) > 1]
    # P=0: {da, lb, fp} x max_delay {1, 2} is one computation, rb x {1, 2} another; P=0.5 none
    assert sorted(len(g) for g in merged) == [2, 6]
    assert all(t.delay.delay_prob == 0 for g in merged for t in g)
    for g in merged:
        rows = [run_trial(t) for t in g]
        strip = [{k: v for k, v in r.items() if k not in _TIMING} for r in rows]
        assert all(s == strip[0] for s in strip[1:]), g[0].computation_key
    # a delayed trial is its own computation, and differs from the zero-delay one
    delayed = next(t for t in trials if t.delay.delay_prob > 0 and t.method == "lb")
    assert delayed.computation_key == delayed.key
    z, s = replace(delayed.delay, delay_prob=0.0), delayed.schedule
    zero = replace(delayed, schedule=replace(s, delay=z, admm=replace(s.admm, d_max=z.d_max)))
    assert run_trial(delayed)["final_primal"] != run_trial(zero)["final_primal"]


def test_mpc_trials_at_zero_delay_share_one_run_for_da_lb_fp(tmp_path, monkeypatch):
    """The MPC runner merges DA, LB and FP at P = 0: their runs must be bit-identical, and every
    row is still written with its own key and method."""
    from swarm.experiments.runner import run_trials
    from swarm.experiments.trials import RECEDING_FIELDS
    from swarm.run.inproc import run_mpc
    from swarm.run.spec import RecedingHorizon

    spec = ExperimentSpec(name="m", kind="mpc", scenario="circle", methods=("da", "lb", "fp", "rb", "fc"), delay_prob=(0.0, 0.6), max_delay=(1, 2), trials=1)
    trials = build_trials(spec)
    groups: dict[str, list] = {}
    for t in trials:
        groups.setdefault(t.computation_key, []).append(t)
    merged = [g for g in groups.values() if len(g) > 1]
    # P=0: {da, lb, fp} x max_delay {1, 2} is one computation; rb, fc and every delayed trial alone
    assert len(merged) == 1 and sorted((t.method, t.delay.max_delay) for t in merged[0]) == [(m, d) for m in ("da", "fp", "lb") for d in (1, 2)]
    assert all(t.delay.delay_prob == 0 for t in merged[0])
    # the claim itself, on a short 4-car run (independent of the runner): identical arrays
    runs = [run_mpc(RecedingHorizon(scenario="circle", n_agents=4, method=m, delay=DelayConfig(0.0, d, 0.0, 3), backend="kinematic", time_limit=0.6, safety=SafetyConfig())) for m, d in (("da", 2), ("lb", 1), ("fp", 2))]
    for r in runs[1:]:
        np.testing.assert_array_equal(r.x, runs[0].x)
        np.testing.assert_array_equal(r.u, runs[0].u)
        assert r.summary["primal_residual"] == runs[0].summary["primal_residual"]
    delayed = [run_mpc(RecedingHorizon(scenario="circle", n_agents=4, method=m, delay=DelayConfig(0.6, 2, 0.0, 3), backend="kinematic", time_limit=0.6, safety=SafetyConfig())) for m in ("da", "fp")]
    assert not np.array_equal(delayed[0].u, delayed[1].u)  # with delays the methods differ
    # the runner: one call per computation, a row for every trial with its own key and method
    calls = []

    def fake(t):
        calls.append(t.key)
        return {f: "" for f in RECEDING_FIELDS} | {"key": t.key, "method": t.method, "delay_prob": t.delay.delay_prob, "max_delay": t.delay.max_delay, "wall_s": len(calls)}

    path = tmp_path / "trials.csv"
    assert run_trials(trials, path, workers=1, fn=fake, fields=RECEDING_FIELDS) == len(trials)
    rows = _rows(path)
    assert len(calls) == len(trials) - 5  # 6 zero-delay DA/LB/FP trials in one run
    assert sorted((r["key"], r["method"], r["max_delay"]) for r in rows) == sorted((t.key, t.method, str(t.delay.max_delay)) for t in trials)
    assert len({r["wall_s"] for r in rows if r["key"] in {t.key for t in merged[0]}}) == 1  # the one run's row


def test_run_trials_runs_each_computation_once_and_writes_every_row(tmp_path):
    from swarm.experiments.runner import run_trials
    from swarm.experiments.trials import ONE_SHOT_FIELDS as FIELDS

    spec = ExperimentSpec(name="eq", kind="trajopt", methods=("da", "lb", "fp", "fc", "central"), delay_prob=(0.0, 0.5), max_delay=(1, 2), trials=2, agents=3, iterations=2)
    trials = build_trials(spec)
    calls = []

    def fake(t):
        calls.append(t.key)
        return {f: "" for f in FIELDS} | {"key": t.key, "method": t.method, "delay_prob": t.delay.delay_prob, "max_delay": t.delay.max_delay, "cost": len(calls)}

    path = tmp_path / "trials.csv"
    assert run_trials(trials, path, workers=1, fn=fake) == len(trials)
    rows = _rows(path)
    assert sorted(r["key"] for r in rows) == sorted(t.key for t in trials)
    # per seed: P=0 gives 2 computations (da/lb/fp, fc), P=0.5 gives 4 methods x 2 max_delay,
    # and the centralised reference (no delay model) one for every condition
    assert len(calls) == 2 * (2 + 8 + 1)
    by_key = {r["key"]: r for r in rows}
    for t in trials:
        r = by_key[t.key]
        assert (r["method"], int(r["max_delay"]), float(r["delay_prob"])) == (t.method, t.delay.max_delay, t.delay.delay_prob)
        rep = by_key[next(u.key for u in trials if u.computation_key == t.computation_key)]
        assert r["cost"] == rep["cost"]


def test_warehouse_report_counts_deliveries_deadlocks_and_failure_modes():
    spec = ExperimentSpec("w", "mpc", ("da", "fc"), (0.3,), (2,), trials=4, scenario="warehouse")
    base = dict(max_delay=2, delay_prob=0.3, makespan_s=np.nan, mean_primal=1.0, mean_dual=0.1, fallbacks=0)
    rows = [
        {**base, "method": "da", "seed": 0, "success": 1, "collisions": 0, "deadlocks": 0, "deliveries": 16, "makespan_s": 13.0},
        {**base, "method": "da", "seed": 1, "success": 0, "collisions": 1, "deadlocks": 2, "deliveries": 3},  # collision wins
        {**base, "method": "da", "seed": 2, "success": 0, "collisions": 0, "deadlocks": 3, "deliveries": 40},
        {**base, "method": "da", "seed": 3, "success": 0, "collisions": 0, "deadlocks": 0, "deliveries": 12},
    ] + [{**base, "method": "fc", "seed": s, "success": 0, "collisions": 0, "deadlocks": 8, "deliveries": 7 + s} for s in range(4)]
    md = tables(rows, spec)
    assert "| DA | 1 / 1 / 1 |" in md and "| FC | 0 / 4 / 0 |" in md
    dl = md.split("**deliveries")[1].split("**")[1]
    assert "| DA | 14 |" in dl and "| FC | 8.5 |" in dl  # medians of 16, 3, 40, 12 and of 7..10
    assert "**robots deadlocked" in md
    circle = tables(rows, ExperimentSpec("c", "mpc", ("da", "fc"), (0.3,), (2,), trials=4))
    assert "**deliveries" not in circle and "failures by mode" in circle


def test_safety_is_an_axis_and_filter_off_keys_stay_as_published(tmp_path):
    from swarm.experiments.spec import ExperimentSpec, build_trials
    from swarm.experiments.trials import RECEDING_FIELDS, widen_header

    one = ExperimentSpec("s", "mpc", ("da", "fc"), (0.0, 0.6), trials=2)
    both = ExperimentSpec("s", "mpc", ("da", "fc"), (0.0, 0.6), trials=2, safety=("off", "on"))
    k1, k2 = [t.key for t in build_trials(one)], [t.key for t in build_trials(both)]
    assert len(k2) == 2 * len(k1) and set(k1) < set(k2)
    assert all(k.endswith("|safety") for k in set(k2) - set(k1))
    assert "circle|da|0.6|2|0|kinematic|piqp" in k1  # the key of every filter-off trial since the solver axis
    # a results file from before the safety columns is widened in place, rows kept
    old = [f for f in RECEDING_FIELDS if not f.startswith("safety") and f != "interventions"]
    p = tmp_path / "trials.csv"
    p.write_text(",".join(old) + "\n" + ",".join("1" if f == "success" else "k" if f == "key" else "" for f in old) + "\n")
    assert widen_header(p, RECEDING_FIELDS) and not widen_header(p, RECEDING_FIELDS)
    import csv

    rows = list(csv.DictReader(p.open()))
    assert rows[0]["key"] == "k" and rows[0]["success"] == "1" and rows[0]["safety"] == ""
    with pytest.raises(ConfigError):
        ExperimentSpec("s", "trajopt", ("da",), (0.0,), safety=("on",))
    with pytest.raises(ConfigError):
        ExperimentSpec("s", "mpc", ("da",), (0.0,), safety=("maybe",))


def test_a_report_of_both_safety_modes_counts_the_trials_it_shows(tmp_path):
    """With `safety = ["off", "on"]` the paper's tables are of the filter-off trials: the count at
    the top is of those (it once said 30 of 300 for 30 of 150), the on rows go to safety-on/."""
    from swarm.experiments.report import write_report

    spec = ExperimentSpec("s", "mpc", ("da", "fc"), (0.0, 0.6), (2,), trials=2, safety=("off", "on"))
    base = {"max_delay": 2, "makespan_s": 6.0, "mean_primal": 1.0, "mean_dual": 0.1, "fallbacks": 0, "collisions": 0, "deadlocks": 0, "wall_s": 1.0,
            "interventions": 0, "safety_brakes": 0, "safety_deadlocks": 0, "safety_ms_p99": 1.0, "success": 1}
    rows = [{**base, "key": f"{m}{p}{s}{mode}", "method": m, "delay_prob": p, "seed": s, "safety": mode} for m in ("da", "fc") for p in (0.0, 0.6) for s in (0, 1) for mode in ("off", "on")]
    some = [r for r in rows if not (r["safety"] == "on" and r["method"] == "fc" and r["seed"] == 1)]  # 14 rows: every off row, 6 of 8 on
    assert "8 of 8 trials in trials.csv" in write_report(some, spec, tmp_path).read_text().splitlines()[2]
    assert "7 of 8 trials in trials.csv" in write_report(some[1:], spec, tmp_path).read_text().splitlines()[2]


def test_rows_land_in_a_results_file_replaced_while_the_sweep_runs(tmp_path):
    """A checkout or an editor that replaces trials.csv mid-sweep (a new file under the same name):
    every later row still lands in it. A handle held for the whole sweep wrote them to the
    unlinked old file, and 27 warehouse trials were lost that way."""
    from swarm.experiments.runner import run_trials
    from swarm.experiments.trials import ONE_SHOT_FIELDS as FIELDS

    trials = build_trials(ExperimentSpec(name="re", kind="trajopt", methods=("da", "fc"), delay_prob=(0.5,), max_delay=(1,), trials=3, agents=3, iterations=2))
    path = tmp_path / "trials.csv"
    calls = []

    def fake(t):
        calls.append(t.key)
        if len(calls) == 3:  # as `git checkout` does: the content so far, in a new file, renamed over
            shutil.copy(path, tmp_path / "copy.csv")
            os.replace(tmp_path / "copy.csv", path)
        return {f: "" for f in FIELDS} | {"key": t.key, "method": t.method, "delay_prob": t.delay.delay_prob, "max_delay": t.delay.max_delay}

    assert run_trials(trials, path, workers=1, fn=fake) == len(trials) == 6
    assert sorted(r["key"] for r in _rows(path)) == sorted(t.key for t in trials)
