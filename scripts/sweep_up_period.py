"""The iteration period of the deployed MPC run against its timing and its outcome.

`swarm up --agents 8 --delay-prob 0.4` runs 8 agent processes, the proxy, the recorder and
the sim on this machine's 2 cores. An agent whose iteration overruns the period T is late:
its messages arrive stale on top of the proxy's delay (staleness > d_max can only come from
timing). This script runs the quick start at several periods and seeds, each once, and
beside it the same configuration in-process (the paper's delay model on a virtual clock, no
overruns), so that the period can be chosen on evidence rather than on one run.

    python scripts/sweep_up_period.py                      # periods 150 200 300, seeds 0-2
    python scripts/sweep_up_period.py --periods 150 250 --seeds 0 1 2 3
    python scripts/sweep_up_period.py --periods 150 --solve-by off 0.65 --no-inprocess   # solves to convergence, and stopped at 0.65 T

Writes docs/sweeps/up_period.csv (one row per run, resumed by key: a re-run skips what is
there) and docs/sweeps/up_period.md. Run it on an otherwise idle machine: every run here is
real time, and anything else on the cores makes agents late.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from swarm.experiments.runner import run_trials  # noqa: E402

CSV = ROOT / "docs" / "sweeps" / "up_period.csv"
MD = ROOT / "docs" / "sweeps" / "up_period.md"
FIELDS = ["key", "runtime", "period_ms", "solve_by", "solver", "seed", "success", "end", "makespan_s", "steps", "min_separation", "fallbacks",
          "late_fraction", "stale_over_dmax", "staleness_mean", "staleness_max", "capped", "sent", "recorded_total", "wall_s"]
P_DELAY, D_MAX, N = 0.4, 2, 8


@dataclass(frozen=True)
class PeriodRun:
    """One run: `zenoh` at an iteration period (ms), with the local solves stopped at a fraction
    `solve_by` of it (None: solves run to convergence), or its `in-process` reference (period None)."""

    runtime: str
    period_ms: float | None
    seed: int
    port: int = 7461  # the embedded router's loopback port; not part of the key
    solve_by: float | None = None
    solver: str = "piqp"  # the local-QP backend; the rows before it existed ran OSQP (their keys name none)

    @property
    def key(self) -> str:
        sv = "" if self.solver == "osqp" else f"{self.solver}-"
        if self.period_ms is None:
            return f"{self.runtime}-{sv}{self.seed}"
        sb = "" if self.solve_by is None else f"sb{self.solve_by:g}-"
        return f"{self.runtime}-{self.period_ms:g}-{sb}{sv}{self.seed}"


def run_one(t: PeriodRun) -> dict:
    r = run_inprocess(t.seed, t.solver) if t.period_ms is None else run_deployed(t.period_ms, t.seed, t.port, t.solve_by, t.solver)
    return {"key": t.key, "runtime": t.runtime, "period_ms": "" if t.period_ms is None else f"{t.period_ms:g}",
            "solve_by": "" if t.solve_by is None else f"{t.solve_by:g}", "solver": t.solver, "seed": t.seed, **r}


def _stale_over(hist: dict, d_max: int) -> float:
    total = sum(hist.values())
    return sum(c for s, c in hist.items() if int(s) > d_max) / total if total else 0.0


def run_deployed(period_ms: float, seed: int, port: int, solve_by: float | None = None, solver: str = "piqp") -> dict:
    with tempfile.TemporaryDirectory(prefix="upsweep-") as out:
        cmd = ["swarm", "up", "--agents", str(N), "--delay-prob", str(P_DELAY), "--max-delay", str(D_MAX), "--seed", str(seed),
               "--period-ms", str(period_ms), "--quiet", "--out", out, "--listen", f"tcp/127.0.0.1:{port}"]
        cmd += ["--solve-by", "off" if solve_by is None else str(solve_by), "--solver", solver]
        t0 = time.time()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.time() - t0
        path = os.path.join(out, "summary.json")
        if not os.path.exists(path):
            raise RuntimeError(f"{' '.join(cmd)} exited {p.returncode} without a summary:\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
        s = json.load(open(path))
    tm, st, msg = s["timings"], s["staleness"], s["messages"]
    done = sum(tm["iterations_done"].values())
    return {
        "success": s["success"], "end": s["end"], "makespan_s": s["makespan_s"], "steps": s["steps"],
        "min_separation": round(s["min_separation"], 3), "fallbacks": s["fallbacks"],
        "late_fraction": round(tm["late_iterations"] / done, 4) if done else "",
        "stale_over_dmax": round(_stale_over(st["histogram"], D_MAX), 4),
        "staleness_mean": round(st["mean"], 3), "staleness_max": st["max"], "capped": tm.get("capped_solves", ""),
        # sent: the agents' messages; recorded_total: everything in the MCAP (with the Foxglove channels)
        "sent": msg["sent"], "recorded_total": msg["recorded_total"], "wall_s": round(wall, 1),
    }


def run_inprocess(seed: int, solver: str = "piqp") -> dict:
    from dataclasses import replace

    from agent.qp_solvers import with_backend
    from agent.safety import SafetyConfig
    from bridge.delay import DelayConfig
    from swarm.run.inproc import run_mpc
    from swarm.run.spec import RecedingHorizon

    t0 = time.time()
    cfg = RecedingHorizon(scenario="circle", method="da", delay=DelayConfig(delay_prob=P_DELAY, max_delay=D_MAX, seed=seed), safety=SafetyConfig())
    r = run_mpc(replace(cfg, solver=with_backend(cfg.solver, solver)))
    s = r.summary
    st = s["staleness"]
    return {
        "success": s["success"], "end": "done" if s["success"] else "collision" if s["collisions"] else "time limit",
        "makespan_s": s["makespan_s"], "steps": len(s["primal_residual"]),
        "min_separation": round(s["min_separation"], 3), "fallbacks": s["fallbacks"], "late_fraction": 0.0,
        "stale_over_dmax": round(_stale_over(st["histogram"], D_MAX), 4) if "histogram" in st else "",
        "staleness_mean": round(st["mean"], 3), "staleness_max": st["max"], "capped": 0, "sent": "", "recorded_total": "",
        "wall_s": round(time.time() - t0, 1),
    }


def late_by_position(mcap: str) -> list[dict]:
    """From a recording's agent metrics: per position of the iteration within its MPC step, how
    many iterations were late, and the wall time of their compute (local + global + dual)."""
    import numpy as np

    from swarm.recorder.log import read_log

    log = read_log(Path(mcap))
    by: dict[int, list] = {}
    for records in log.metrics.values():
        for t, r in records.items():
            by.setdefault(t % log.schedule.iters_per_step, []).append(r)
    out = []
    for k in sorted(by):
        c = np.array([r.compute_ms for r in by[k]])
        out.append({"position": k, "iterations": len(by[k]), "late": sum(r.late for r in by[k]), "compute_ms_median": round(float(np.median(c)), 1),
                    "compute_ms_p95": round(float(np.percentile(c, 95)), 1), "compute_ms_max": round(float(c.max()), 1)})
    return out


def write_md(rows: list[dict]) -> None:
    lines = [
        "# The deployed MPC run's iteration period against timing and outcome",
        "",
        f"`python scripts/sweep_up_period.py` (this file is written by it): `swarm up --agents {N} --delay-prob {P_DELAY}"
        f" --max-delay {D_MAX} --seed S --period-ms T`, each once, on this 2-core machine with nothing else running; beside"
        " it the same configuration in-process (`run_mpc`, the paper's delay model on a virtual clock: no overruns).",
        "",
        "late: iterations that overran their period, of all done. stale > d_max: consumed values whose staleness exceeds"
        " the proxy's largest delay, which only timing can cause. solve by: `--solve-by`, the fraction of T at which"
        " every local solve stops with its current iterate (- : solves run to convergence); capped: solves so stopped.",
        "",
        "| runtime | solver | T (ms) | solve by | seed | result | makespan (s) | min sep (m) | fallbacks | late | stale > d_max | staleness mean / max | capped | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    key = lambda r: (r.get("solver") or "osqp", r["runtime"] != "in-process", float(r["period_ms"] or 0), float(r["solve_by"] or 0), int(r["seed"]))  # noqa: E731
    for r in sorted(rows, key=key):
        res = "SUCCESS" if r["success"] == "True" else f"FAILURE ({r['end']})"
        late = f"{100 * float(r['late_fraction']):.1f} %" if r["late_fraction"] != "" else ""
        so = f"{100 * float(r['stale_over_dmax']):.1f} %" if r["stale_over_dmax"] != "" else ""
        mk = f"{float(r['makespan_s']):.3f}" if r["makespan_s"] else "-"
        lines.append(f"| {r['runtime']} | {r.get('solver') or 'osqp'} | {r['period_ms'] or '-'} | {r['solve_by'] or '-'} | {r['seed']} | {res} | {mk} | {r['min_separation']} | {r['fallbacks']} | {late} | {so} | {r['staleness_mean']} / {r['staleness_max']} | {r['capped']} | {r['wall_s']} |")
    lines.append("")
    MD.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--periods", type=float, nargs="+", default=[150.0, 200.0, 300.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--port", type=int, default=7461)
    ap.add_argument("--solve-by", type=lambda v: None if v == "off" else float(v), nargs="+", default=[None], metavar="FRAC",
                    help="deployed runs with `swarm up --solve-by FRAC` for each value; `off` (the default): solves run to convergence")
    ap.add_argument("--solver", default="piqp", choices=("osqp", "piqp", "hybrid"), help="local-QP backend of every run (default: the MPC default, piqp)")
    ap.add_argument("--no-inprocess", action="store_true")
    ap.add_argument("--no-deployed", action="store_true", help="only the in-process references (need no idle machine)")
    ap.add_argument("--late", metavar="RUN.mcap", help="only print late iterations by position in the step, from a recording")
    a = ap.parse_args(argv)
    if a.late:
        for r in late_by_position(a.late):
            print(r)
        return 0
    runs = [] if a.no_inprocess else [PeriodRun("in-process", None, s, solver=a.solver) for s in a.seeds]
    runs += [] if a.no_deployed else [PeriodRun("zenoh", p, s, a.port, sb, a.solver) for s in a.seeds for p in a.periods for sb in a.solve_by]
    # one at a time: every deployed run is real time and needs the cores to itself
    fields = ("success", "end", "makespan_s", "late_fraction", "stale_over_dmax", "wall_s")
    run_trials(runs, CSV, workers=1, fn=run_one, fields=FIELDS, progress=lambda n, total, r: print(r["key"], {k: r[k] for k in fields}, flush=True))
    with CSV.open(newline="") as f:
        write_md(list(csv.DictReader(f)))
    print(f"wrote {CSV.relative_to(ROOT)} and {MD.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
