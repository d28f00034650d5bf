"""Load and soak of the real multi-process system: run one `swarm up` tree and sample the memory
(RSS) and CPU of every process in it, to show that nothing grows and nothing is lost.

    python scripts/soak.py --out docs/reliability/soak-8 -- --scenario warehouse --agents 8 --time-limit 60
    python scripts/soak.py --out docs/reliability/load-32 -- --scenario trajopt --agents 32 --iterations 200 --horizon 12 --period-ms 400

Everything after `--` goes to `swarm up` (with `--out` and `--listen` chosen here). Writes
OUT/rss.csv (t, role, pid, rss_mib, cpu_s) and OUT/soak.md, and prints per role the RSS at
start (first sample after the clock starts) and at the end, with the run's result line.
Needs psutil (`pip install -e '.[bench]'`).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from swarm.core.transport import free_loopback_port  # noqa: E402


def _role(p: psutil.Process) -> str:
    cmd = p.cmdline()
    if "agent.node" in cmd:
        return f"agent-{cmd[cmd.index('--id') + 1]}" if "--id" in cmd else "agent"
    for mod, role in (("bridge.proxy", "proxy"), ("swarm.recorder.node", "recorder"), ("sim.node", "sim")):
        if mod in cmd:
            return role
    return p.name()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="folder for the run and the RSS samples")
    ap.add_argument("--every", type=float, default=5.0, help="seconds between samples (> 0)")
    ap.add_argument("--warmup", type=float, default=60.0, help="seconds after launch before the 'start' RSS (imports, QP setup, first buffers)")
    ap.add_argument("up_args", nargs=argparse.REMAINDER, help="-- then swarm up's arguments")
    a = ap.parse_args()
    if not a.every > 0:
        ap.error(f"--every={a.every}: must be > 0")
    up_args = [x for x in a.up_args if x != "--"]
    a.out.mkdir(parents=True, exist_ok=True)
    run_dir = a.out / "run"
    cmd = [sys.executable, "-m", "swarm.cli", "up", "-q", "--out", str(run_dir), "--listen", f"tcp/127.0.0.1:{free_loopback_port()}", "--run", a.out.name.replace(".", "_"), *up_args]
    print("running:", " ".join(cmd), flush=True)
    t0 = time.monotonic()
    sup = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    top = psutil.Process(sup.pid)
    rows: list[dict] = []
    out_lines: list[str] = []
    import threading

    reader = threading.Thread(target=lambda: out_lines.extend(sup.stdout), daemon=True)
    reader.start()
    while sup.poll() is None:
        t = time.monotonic() - t0
        try:
            procs = [top, *top.children(recursive=True)]
        except psutil.NoSuchProcess:
            break
        for p in procs:
            try:
                with p.oneshot():
                    rows.append({"t": round(t, 1), "role": "supervisor" if p.pid == top.pid else _role(p), "pid": p.pid,
                                 "rss_mib": round(p.memory_info().rss / 2**20, 1), "cpu_s": round(sum(p.cpu_times()[:2]), 1)})
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                continue
        try:
            sup.wait(timeout=a.every)
        except subprocess.TimeoutExpired:
            pass
    reader.join(timeout=5)
    wall = time.monotonic() - t0
    with (a.out / "rss.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["t", "role", "pid", "rss_mib", "cpu_s"])
        w.writeheader()
        w.writerows(rows)
    # start = the first sample after the warm-up (imports, QP setup and the first buffers are not growth)
    by_role: dict[str, list[dict]] = {}
    for r in rows:
        by_role.setdefault(r["role"], []).append(r)
    t_full = min((r["t"] for r in rows if r["t"] >= a.warmup), default=0.0)
    lines = [f"# Soak: swarm up {' '.join(up_args)}", "", f"exit code {sup.returncode}, wall {wall:.0f} s, {len({r['t'] for r in rows})} samples every {a.every:g} s", ""]
    lines += ["```", *[ln.rstrip() for ln in out_lines if ln.strip()][-6:], "```", ""]
    lines += ["| role | RSS after warm-up (MiB, t=%.0f s) | RSS at end (MiB) | change | peak | CPU s |" % t_full, "|---|---|---|---|---|---|"]
    growth = []
    for role in sorted(by_role, key=lambda r: (not r.startswith("agent"), len(r), r)):
        rs = by_role[role]
        start = next((r for r in rs if r["t"] >= t_full), rs[0])
        end = rs[-1]
        growth.append(end["rss_mib"] - start["rss_mib"])
        lines.append(f"| {role} | {start['rss_mib']:.1f} | {end['rss_mib']:.1f} | {end['rss_mib'] - start['rss_mib']:+.1f} | {max(r['rss_mib'] for r in rs):.1f} | {end['cpu_s']:.1f} |")
    summary = run_dir / "summary.json"
    if summary.exists():
        s = json.loads(summary.read_text())
        m = s.get("messages", {})
        lines += ["", f"success={s.get('success')} messages sent={m.get('sent')} recorded={m.get('recorded')} recorded_total={m.get('recorded_total')} rejected={m.get('rejected')}"]
    if growth:
        lines += ["", f"largest RSS change of any process after the warm-up: {max(growth, key=abs):+.1f} MiB"]
    (a.out / "soak.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return sup.returncode


if __name__ == "__main__":
    sys.exit(main())
