"""`swarm bench --deploy`: what the multi-process system costs on this machine.

1. Latency of one agent message through the proxy (agent -> router -> proxy -> router ->
   agent) on loopback, with a realistic copy message (K=40 double integrators, ~4 KiB).
2. A real `swarm up` of 8 agents at zero added delay, read back from its recording: the
   share of an iteration spent solving, in transport (the last fresh message of each
   round, the critical path) and waiting for slower peers.
3. The quick start's control step (8 Dubins cars, P 0.4) in one process (`swarm plan`) and
   deployed (`swarm up`), run one after the other for each seed: the mean wall time of a
   step in each, the deployed tree's compute bound (its agents' CPU for a step over the
   cores) and the ratios. The in-process step is every agent's work on one core, so it over
   the cores is the bound the deployed tree could reach if the runtime cost nothing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from agent.admm import ADMMConfig
from agent.messages import CopyMsg
from bridge.delay import DelayConfig
from sim.scenarios.trajopt import CircleSwapConfig
from swarm.core.keys import PROXY, out_key, parse_key, roster_key
from swarm.core.transport import client_config, free_loopback_port, router_config
from swarm.core.wire import decode, encode_message
from swarm.deploy import UpConfig, run_up
from swarm.recorder import iter_recording
from swarm.run.shared import SHARED
from swarm.run.spec import OneShot, RunSpec

__all__ = ["bench_deploy", "iteration_shares", "message_path", "mpc_step_compare", "proxy_latency"]

REPO_ROOT = Path(__file__).resolve().parent.parent


def proxy_latency(n: int = 500, K: int = 40, timeout_s: float = 30.0) -> dict:
    """n sequential messages agent 0 -> proxy -> agent 1; one-way latency in ms (same clock)."""
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    run = "bench"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), OPENBLAS_NUM_THREADS="1")
    router = zenoh.open(router_config(ep))
    proxy = None
    try:
        present = threading.Event()
        lsub = router.liveliness().declare_subscriber(roster_key(run, PROXY), lambda s: present.set(), history=True)
        proxy = subprocess.Popen(
            [sys.executable, "-m", "bridge.proxy", "--connect", ep, "--run", run, "--period-ms", "1000", "--parent-pid", str(os.getpid())],
            env=env, cwd=str(REPO_ROOT), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        if not present.wait(timeout_s):
            raise RuntimeError("the proxy did not come up")
        a = zenoh.open(client_config(ep))
        b = zenoh.open(client_config(ep))
        got = threading.Event()
        arrival: list[int] = []

        def on_in(sample):
            arrival.append(time.perf_counter_ns())
            got.set()

        sub = b.declare_subscriber(f"swarm/{run}/in/1/0/lg", on_in)
        pub = a.declare_publisher(out_key(run, 0, 1, "lg"), congestion_control=zenoh.CongestionControl.BLOCK)
        rng = np.random.default_rng(0)
        msg = CopyMsg(0, 1, 0, rng.normal(size=(K + 1, 4)), rng.normal(size=(K, 2)), rng.normal(size=(K + 1, 4)), rng.normal(size=(K, 2)), 0.1, 0.001)
        lat = []
        size = 0
        for k in range(n + 20):  # the first 20 warm the route up
            data = encode_message(CopyMsg(0, 1, k, msg.x, msg.u, msg.y, msg.lam, msg.rho, msg.mu), run, k + 1)
            size = len(data)
            got.clear()
            t0 = time.perf_counter_ns()
            pub.put(data)
            if not got.wait(5.0):
                raise RuntimeError(f"message {k} did not come back through the proxy within 5 s")
            if k >= 20:
                lat.append((arrival[-1] - t0) / 1e6)
        sub.undeclare()
        pub.undeclare()
        a.close()
        b.close()
        lsub.undeclare()
        v = np.array(lat)
        return {"messages": n, "bytes": size, "median_ms": float(np.median(v)), "p99_ms": float(np.percentile(v, 99)), "max_ms": float(v.max())}
    finally:
        if proxy is not None:
            proxy.terminate()
            try:
                proxy.wait(5)
            except subprocess.TimeoutExpired:
                proxy.kill()
        router.close()


def iteration_shares(out: Path, run: str) -> dict:
    """Solve / transport / peer-wait shares of the active part of each agent-iteration, from run.mcap."""

    rows = []
    for m in iter_recording(out / "run.mcap"):
        if m.fmt == "envelope" and "/metrics/" in m.topic:
            env = decode(m.data, run=run, key=m.topic)
            if env.kind == "metrics":
                p = env.payload
                rows.append((p["compute_ms"], p["comm_ms"], p["wait_ms"], p["late"]))
    a = np.array([r[:3] for r in rows])
    compute, comm, wait = a[:, 0], a[:, 1], a[:, 2]
    comm = np.minimum(comm, wait)  # transport counts only where the agent had to wait for it
    active = compute + wait  # from the period start to the end of the dual update
    tot = active.sum()
    return {
        "agent_iterations": len(rows),
        "late": int(sum(r[3] for r in rows)),
        "compute_ms_median": float(np.median(compute)),
        "wait_ms_median": float(np.median(wait)),
        "comm_ms_median": float(np.median(comm)),
        "comm_ms_p95": float(np.percentile(comm, 95)),
        "share_solve": float(compute.sum() / tot),
        "share_comm": float(comm.sum() / tot),
        "share_peer_wait": float((wait - comm).sum() / tot),
    }


def deployed_iteration(agents: int = 8, iterations: int = 10, period_ms: float = 2000.0) -> dict:
    sc = CircleSwapConfig(**{**SHARED.scenario_kwargs(), "n_agents": agents})
    admm = ADMMConfig(**{**SHARED.admm_kwargs(), "d_max": 0})
    plan = OneShot(scenario=sc, admm=admm, delay=DelayConfig(), iterations=iterations)
    with tempfile.TemporaryDirectory() as tmp:
        run = "bench-deploy"
        cfg = UpConfig(spec=RunSpec(plan), run=run, out=Path(tmp), agents=agents, listen=f"tcp/127.0.0.1:{free_loopback_port()}", period_s=period_ms / 1e3, progress=False)
        res = run_up(cfg)
        if res.summary is None:
            raise RuntimeError(f"the benchmark run failed: {res.reason}")
        shares = iteration_shares(Path(tmp), run)
        traffic = message_path(Path(tmp) / "run.mcap", shares["agent_iterations"])
    return {"agents": agents, "iterations": iterations, "period_ms": period_ms, "cores": os.cpu_count(), **shares, **traffic}


def message_path(mcap: Path, agent_iterations: int) -> dict:
    """What one agent message costs the network and the recording, from the recording: the
    publications per agent message (its `out`, the proxy's `in`, and a decision if logged), and
    the file's bytes per agent-iteration."""
    n = {"out": 0, "in": 0, "decision": 0}
    for m in iter_recording(mcap):
        k = parse_key(m.topic)
        if k is not None and k.section in n:
            n[k.section] += 1
    return {
        "agent_messages": n["out"],
        "publications_per_agent_message": (n["out"] + n["in"] + n["decision"]) / max(n["out"], 1),
        "recording_bytes_per_agent_iteration": mcap.stat().st_size / max(agent_iterations, 1),
    }


def _swarm(args: list[str], out: Path) -> dict:
    """Run `swarm ARGS --out OUT -q` as a user would; its summary.json."""
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    p = subprocess.run([sys.executable, "-m", "swarm.cli", *args, "--out", str(out), "-q"], env=env, cwd=str(REPO_ROOT), capture_output=True, text=True)
    path = out / "summary.json"
    if p.returncode not in (0, 1) or not path.is_file():  # 1: the run ended without success, still measured
        raise RuntimeError(f"swarm {' '.join(args)} exited {p.returncode}: {p.stderr.strip()[-400:]}")
    return json.loads(path.read_text())


def mpc_step_compare(seeds=(0,), time_limit: float = 3.0, agents: int = 8, delay_prob: float = 0.4) -> dict:
    """The quick start's control step in one process and deployed, interleaved per seed."""
    common = ["--scenario", "circle", "--agents", str(agents), "--delay-prob", str(delay_prob), "--time-limit", str(time_limit)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for s in seeds:
            a = _swarm(["plan", *common, "--seed", str(s)], Path(tmp) / f"plan-{s}")
            b = _swarm(["up", *common, "--seed", str(s)], Path(tmp) / f"up-{s}")
            ta, tb = a["timings"], b["timings"]
            cores = tb.get("cores") or os.cpu_count()
            rows.append({
                "seed": s, "steps": len(ta["mpc_step_ms"]), "inproc_step_ms": ta["mpc_step_ms_mean"], "deployed_step_ms": tb["mpc_step_ms_mean"],
                "deployed_over_inproc": tb["mpc_step_ms_mean"] / ta["mpc_step_ms_mean"],
                "deployed_over_inproc_per_core": tb["mpc_step_ms_mean"] / (ta["mpc_step_ms_mean"] / cores),
                "compute_bound_ms": tb.get("compute_bound_ms_mean"), "step_over_bound": tb.get("step_over_bound"),
                "period_ms": tb.get("period_ms"), "late_iterations": tb.get("late_iterations"),
                "cpu_ms_median": tb.get("cpu_ms_median"), "cpu_ms_p99": tb.get("cpu_ms_p99"), "cores": cores,
            })
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("inproc_step_ms", "deployed_step_ms", "deployed_over_inproc", "deployed_over_inproc_per_core", "step_over_bound") if all(r[k] is not None for r in rows)}
    return {"agents": agents, "delay_prob": delay_prob, "time_limit_s": time_limit, "runs": rows, "mean": mean}


def bench_deploy(quick: bool = False) -> dict:
    return {
        "proxy_latency": proxy_latency(n=100 if quick else 500),
        "iteration": deployed_iteration(iterations=4 if quick else 10),
        "mpc_step": mpc_step_compare(seeds=(0,) if quick else (0, 1), time_limit=1.5 if quick else 3.0),
    }


if __name__ == "__main__":
    print(json.dumps(bench_deploy(quick="--quick" in sys.argv), indent=2))
