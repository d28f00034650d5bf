"""Recording overhead of one deployed run: bytes per agent per iteration and the recorder's CPU share.

Runs `swarm up` (default: 8 agents, DA-ADMM, P_delay 0.4, 30 iterations) on a free loopback
port, then reads the recorder's own accounting (logs/recorder.log) and the CPU time of the
whole process tree (getrusage of the waited-for children). Prints one JSON object.

    python scripts/bench_recording.py [--agents 8] [--iterations 30] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # this checkout, not an installed copy

from swarm.core.transport import free_loopback_port  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--delay-prob", type=float, default=0.4)
    ap.add_argument("--period-ms", type=float, default=1000.0)
    ap.add_argument("--out", type=Path, default=REPO / "recordings" / "bench-recording")
    a = ap.parse_args()
    run = "bench-recording"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    cmd = [sys.executable, "-m", "swarm.cli", "up", "--agents", str(a.agents), "--iterations", str(a.iterations), "--delay-prob", str(a.delay_prob),
           "--period-ms", str(a.period_ms), "--run", run, "--out", str(a.out), "--listen", f"tcp/127.0.0.1:{free_loopback_port()}", "--quiet"]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    tree_cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    line = [ln for ln in (a.out / "logs" / "recorder.log").read_text().splitlines() if ln.startswith('{"recorder"')]
    if not line:
        print(p.stdout, p.stderr, file=sys.stderr)
        return 1
    rec = json.loads(line[-1])["recorder"]
    summary = json.loads((a.out / "summary.json").read_text())
    n, it = a.agents, a.iterations
    res = {
        "exit_code": p.returncode,
        "agents": n,
        "iterations": it,
        "period_ms": a.period_ms,
        "wall_s": round(wall, 2),
        "messages_recorded": rec["recorded"],
        "messages_sent_by_agents": summary["messages"]["sent"],
        "viz_messages": rec["viz_messages"],
        "file_bytes": rec["file_bytes"],
        "bytes_per_agent_iteration": {
            "file_zstd": round(rec["file_bytes"] / (n * it)),
            "raw_payload_uncompressed": round(rec["bytes"] / (n * it)),
            "viz_payload_uncompressed": round(rec["viz_bytes"] / (n * it)),
        },
        "recorder_cpu_s": round(rec["cpu_s"], 2),
        "tree_cpu_s": round(tree_cpu, 2),
        "recorder_cpu_share_of_tree": round(rec["cpu_s"] / tree_cpu, 4) if tree_cpu > 0 else None,
        "recorder_cores_used": round(rec["cpu_s"] / wall, 4),
        "recorder_max_backlog": rec["max_backlog"],
        "viz_errors": rec["viz_errors"],
    }
    print(json.dumps(res, indent=2))
    return 0 if p.returncode in (0, 1) else p.returncode


if __name__ == "__main__":
    sys.exit(main())
