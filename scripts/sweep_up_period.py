"""The iteration period of the deployed MPC run against its timing and its outcome.

`swarm up --agents 8 --delay-prob 0.4` runs 8 agent processes, the proxy, the recorder and
the sim on this machine's 2 cores. An agent whose iteration overruns the period T is late:
its messages arrive stale on top of the proxy's delay (staleness > d_max can only come from
timing). This script runs the quick start at several periods and seeds, each once, and
beside it the same configuration in-process (the paper's delay model on a virtual clock, no
overruns), so that the period can be chosen on evidence rather than on one run.

    python scripts/sweep_up_period.py                      # periods 150 200 300, seeds 0-2
    python scripts/sweep_up_period.py --periods 150 250 --seeds 0 1 2 3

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

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CSV = os.path.join(ROOT, "docs", "sweeps", "up_period.csv")
MD = os.path.join(ROOT, "docs", "sweeps", "up_period.md")
FIELDS = ["key", "runtime", "period_ms", "seed", "success", "end", "makespan_s", "steps", "min_separation", "fallbacks",
          "late_fraction", "stale_over_dmax", "staleness_mean", "staleness_max", "sent", "recorded_total", "wall_s"]
P_DELAY, D_MAX, N = 0.4, 2, 8


def _rows() -> list[dict]:
    if not os.path.exists(CSV):
        return []
    with open(CSV, newline="") as f:
        return list(csv.DictReader(f))


def _append(row: dict) -> None:
    new = not os.path.exists(CSV)
    with open(CSV, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS, lineterminator="\n")
        if new:
            w.writeheader()
        w.writerow(row)


def _stale_over(hist: dict, d_max: int) -> float:
    total = sum(hist.values())
    return sum(c for s, c in hist.items() if int(s) > d_max) / total if total else 0.0


def run_deployed(period_ms: float, seed: int, port: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="upsweep-") as out:
        cmd = ["swarm", "up", "--agents", str(N), "--delay-prob", str(P_DELAY), "--max-delay", str(D_MAX), "--seed", str(seed),
               "--period-ms", str(period_ms), "--quiet", "--out", out, "--listen", f"tcp/127.0.0.1:{port}"]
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
        "staleness_mean": round(st["mean"], 3), "staleness_max": st["max"],
        # sent: the agents' messages; recorded_total: everything in the MCAP (with the Foxglove channels)
        "sent": msg["sent"], "recorded_total": msg["recorded_total"], "wall_s": round(wall, 1),
    }


def run_inprocess(seed: int) -> dict:
    from bridge.delay import DelayConfig
    from swarm.mpc import MPCConfig, run_mpc

    t0 = time.time()
    r = run_mpc(MPCConfig(scenario="circle", method="da", delay=DelayConfig(delay_prob=P_DELAY, max_delay=D_MAX, seed=seed)))
    s = r.summary
    st = s["staleness"]
    return {
        "success": s["success"], "end": "done" if s["success"] else "collision" if s["collisions"] else "time limit",
        "makespan_s": s["makespan_s"], "steps": len(s["primal_residual"]),
        "min_separation": round(s["min_separation"], 3), "fallbacks": s["fallbacks"], "late_fraction": 0.0,
        "stale_over_dmax": round(_stale_over(st["histogram"], D_MAX), 4) if "histogram" in st else "",
        "staleness_mean": round(st["mean"], 3), "staleness_max": st["max"], "sent": "", "recorded_total": "",
        "wall_s": round(time.time() - t0, 1),
    }


def late_by_position(mcap: str, iters_per_step: int = 10) -> list[dict]:
    """From a recording's agent metrics: per position of the iteration within its MPC step, how
    many iterations were late, and the wall time of their compute (local + global + dual)."""
    import numpy as np

    from swarm.envelope import decode
    from swarm.errors import MessageError
    from swarm.recorder import iter_recording

    by: dict[int, list[tuple[bool, float]]] = {}
    for m in iter_recording(mcap):
        if m.fmt != "envelope" or "/metrics/" not in m.topic:
            continue
        try:
            e = decode(m.data, run=m.topic.split("/")[1], key=m.topic)
        except MessageError:
            continue
        if "compute_ms" in e.payload:  # per-iteration metrics, not the final summary
            by.setdefault(e.it % iters_per_step, []).append((bool(e.payload["late"]), float(e.payload["compute_ms"])))
    out = []
    for k in sorted(by):
        late = [x[0] for x in by[k]]
        c = np.array([x[1] for x in by[k]])
        out.append({"position": k, "iterations": len(late), "late": sum(late), "compute_ms_median": round(float(np.median(c)), 1),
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
        " the proxy's largest delay, which only timing can cause.",
        "",
        "| runtime | T (ms) | seed | result | makespan (s) | min sep (m) | fallbacks | late | stale > d_max | staleness mean / max | wall (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    key = lambda r: (r["runtime"] != "in-process", float(r["period_ms"] or 0), int(r["seed"]))  # noqa: E731
    for r in sorted(rows, key=key):
        res = "SUCCESS" if r["success"] == "True" else f"FAILURE ({r['end']})"
        late = f"{100 * float(r['late_fraction']):.1f} %" if r["late_fraction"] != "" else ""
        so = f"{100 * float(r['stale_over_dmax']):.1f} %" if r["stale_over_dmax"] != "" else ""
        mk = f"{float(r['makespan_s']):.3f}" if r["makespan_s"] else "-"
        lines.append(f"| {r['runtime']} | {r['period_ms'] or '-'} | {r['seed']} | {res} | {mk} | {r['min_separation']} | {r['fallbacks']} | {late} | {so} | {r['staleness_mean']} / {r['staleness_max']} | {r['wall_s']} |")
    lines.append("")
    with open(MD, "w") as f:
        f.write("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--periods", type=float, nargs="+", default=[150.0, 200.0, 300.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--port", type=int, default=7461)
    ap.add_argument("--no-inprocess", action="store_true")
    ap.add_argument("--no-deployed", action="store_true", help="only the in-process references (need no idle machine)")
    ap.add_argument("--late", metavar="RUN.mcap", help="only print late iterations by position in the step, from a recording")
    a = ap.parse_args(argv)
    if a.late:
        for r in late_by_position(a.late):
            print(r)
        return 0
    done = {r["key"] for r in _rows()}
    todo = [] if a.no_inprocess else [("in-process", None, s) for s in a.seeds]
    todo += [] if a.no_deployed else [("zenoh", p, s) for s in a.seeds for p in a.periods]
    for runtime, period, seed in todo:
        key = f"{runtime}-{period:g}-{seed}" if period is not None else f"{runtime}-{seed}"
        if key in done:
            continue
        r = run_deployed(period, seed, a.port) if period is not None else run_inprocess(seed)
        row = {"key": key, "runtime": runtime, "period_ms": "" if period is None else f"{period:g}", "seed": seed, **r}
        _append(row)
        print(key, {k: row[k] for k in ("success", "end", "makespan_s", "late_fraction", "stale_over_dmax", "wall_s")}, flush=True)
    write_md(_rows())
    print(f"wrote {os.path.relpath(CSV, ROOT)} and {os.path.relpath(MD, ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
