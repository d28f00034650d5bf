"""A stranger's flood against whole deployed runs: does it stop, stall or change them?

Starts `swarm up` (the quick start's MPC with 6 agents, or an 8-agent trajopt), and from 4 s
after the agents start iterating, for 6 s, a client with no credentials and no run key answers
every key it overhears with forged versions of what it heard (tests/integration/forge.py: every
counter moved to +10^12, -5 and +1 ahead, senders spoofed, fields stringified, 8 MB payloads,
garbage, halves, replays with their seals, liveliness tokens of members and strangers). For each
run: the exit code, the verdict line, whether `swarm replay --summary` of the recording equals
summary.json, and what the processes dropped by reason.

    python scripts/diag/flood_up.py --kind mpc --seeds 0 1 2 3 4
    python scripts/diag/flood_up.py --kind trajopt --seeds 0 1 2 3 4

Writes docs/sweeps/flood_up.csv (one row per run, resumed by key).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.integration.forge import Forger  # noqa: E402
from tests.integration.util import finish, start_up  # noqa: E402

ARGS = {
    "mpc": ["--agents", "6", "--delay-prob", "0.4", "-q"],
    "trajopt": ["--scenario", "trajopt", "--agents", "8", "-q"],
}
FIELDS = ["kind", "seed", "exit", "verdict", "forged_sent", "rejected_by_reason", "replay_equal", "wall_s"]


def one(kind: str, seed: int, tmp: Path) -> dict:
    run = f"flood-{kind}-{seed}"
    p, ep, out = start_up(tmp, run, *ARGS[kind], "--seed", str(seed))
    f = Forger(ep, run, after_s=4.0, for_s=6.0)
    f.t.start()
    try:
        rc = finish(p, 1800)
    finally:
        f.stop.set()
        f.t.join(10)
    verdict = next((ln for ln in reversed(p.lines) if ln.startswith(("SUCCESS", "FAILURE", "FAILED"))), "")
    s = json.loads((Path(out) / "summary.json").read_text())
    again = Path(out) / "again.json"
    r = subprocess.run([sys.executable, "-m", "swarm.cli", "replay", str(Path(out) / "run.mcap"), "--summary-out", str(again)], capture_output=True, text=True)
    equal = r.returncode == 0 and json.loads(again.read_text()) == s
    return {"kind": kind, "seed": seed, "exit": rc, "verdict": verdict, "forged_sent": f.total,
            "rejected_by_reason": json.dumps(s["messages"]["rejected_by_reason"], sort_keys=True), "replay_equal": equal,
            "wall_s": (s.get("timings") or {}).get("wall_s")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kind", choices=sorted(ARGS), required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "sweeps" / "flood_up.csv")
    a = ap.parse_args()
    done = set()
    if a.out.exists():
        with open(a.out) as fh:
            done = {(r["kind"], int(r["seed"])) for r in csv.DictReader(fh)}
    for seed in a.seeds:
        if (a.kind, seed) in done:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            row = one(a.kind, seed, Path(tmp))
        new = not a.out.exists()
        with open(a.out, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=FIELDS)
            if new:
                w.writeheader()
            w.writerow(row)
        print(f"{a.kind} seed {seed}: exit {row['exit']}, forged {row['forged_sent']}, replay equal {row['replay_equal']}: {row['verdict'][:160]}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
