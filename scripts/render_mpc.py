"""Render one MPC run (PyBullet backend) to docs/mpc/: an animated GIF and a PNG strip.

    python scripts/render_mpc.py [--scenario circle] [--method da] [--delay-prob 0.4] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.safety import SafetyConfig
from bridge.delay import DelayConfig  # noqa: E402
from swarm.replay.render import render_gif, render_strip  # noqa: E402
from swarm.replay.view import RunView  # noqa: E402
from swarm.run.inproc import run_mpc  # noqa: E402
from swarm.run.spec import RecedingHorizon  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--method", default="da")
    ap.add_argument("--delay-prob", type=float, default=0.4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", default="pybullet")
    a = ap.parse_args()
    r = run_mpc(RecedingHorizon(scenario=a.scenario, method=a.method, delay=DelayConfig(a.delay_prob, 2, 0.0, a.seed), backend=a.backend, safety=SafetyConfig()))
    out = ROOT / "docs" / "mpc"
    stem = f"{a.scenario}_{a.method}_p{a.delay_prob}_s{a.seed}"
    v = RunView.of_result(r)
    g, n = render_gif(v, out / f"{stem}.gif", max_frames=100)
    p = render_strip(v, out / f"{stem}.png")
    s = r.summary
    print(json.dumps({"gif": str(g.relative_to(ROOT)), "frames": n, "png": str(p.relative_to(ROOT)), "success": s["success"], "makespan_s": s["makespan_s"], "collisions": s["collisions"], "min_separation": s["min_separation"], "fallbacks": s["fallbacks"]}))


if __name__ == "__main__":
    main()
