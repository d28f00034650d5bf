"""Experiment trials through the real multi-process system (`--transport zenoh`): one `swarm up`
tree per trial on its own loopback port, the same configuration as the in-process trial.

Each trial's recording, summary.json and logs stay in `<out>/runs/<trial>/` (or only the
summary with `keep_recordings=False`), so a result can be opened and checked afterwards.
"""

from __future__ import annotations

import re
import socket
import time
from dataclasses import dataclass, replace
from pathlib import Path

from swarm.errors import ConfigError

__all__ = ["ZenohOptions", "up_trial_summary", "TRANSPORTS"]

TRANSPORTS = ("inproc", "zenoh")


@dataclass(frozen=True)
class ZenohOptions:
    """How a trial runs over sockets: where its run folders go, the iteration period, and whether
    the MCAP is kept (it is always written; dropping it after the summary saves disk in big sweeps)."""

    root: Path
    period_ms: float | None = None  # None: swarm up's default for the kind (trajopt 1000, MPC 150)
    keep_recordings: bool = True
    wait_timeout_s: float = 120.0

    def __post_init__(self) -> None:
        if self.period_ms is not None and not self.period_ms > 0:
            raise ConfigError("--period-ms", self.period_ms, "> 0 ms")


def _free_port() -> int:
    # the OS picks a free loopback port; the router binds it a moment later (a race another
    # process could win only by binding the same ephemeral port in between)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_id(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_\-]", "_", key)[:64]


def up_trial_summary(trial, opts: ZenohOptions) -> dict:
    """Run one trial (a runner.Trial or mpc_trials.MPCTrial) as a `swarm up` tree; its summary.

    A tree that fails (a process died, a timeout) raises: a trial that did not run is not a
    failed trial, and must not enter the table as one.
    """
    from swarm.cli_deploy import DEFAULT_MPC_PERIOD_MS, DEFAULT_PERIOD_MS
    from swarm.plan import PlanConfig
    from swarm.up import EXIT_OK, EXIT_PLAN_FAILED, UpConfig, run_up

    run = _run_id(trial.key)
    out = opts.root / "runs" / run
    listen = f"tcp/127.0.0.1:{_free_port()}"
    if hasattr(trial, "scenario") and isinstance(trial.scenario, str):  # an MPC trial
        from swarm.mpc import MPCConfig

        mpc = MPCConfig(scenario=trial.scenario, method=trial.method, delay=trial.delay, backend=trial.backend, margin=trial.margin)
        period = (opts.period_ms or DEFAULT_MPC_PERIOD_MS) / 1e3
        cfg = UpConfig(plan=None, mpc=mpc, run=run, out=out, agents=mpc.n_agents, listen=listen, period_s=period, wait_timeout_s=opts.wait_timeout_s, progress=False)
    else:
        if trial.admm.method == "central":
            raise ConfigError("methods", "central", "a distributed method for --transport zenoh (the centralised reference has no network)")
        admm = replace(trial.admm, d_max=trial.delay.d_max, r_min=trial.scenario.r_min)
        plan = PlanConfig(scenario=trial.scenario, admm=admm, delay=trial.delay, iterations=trial.iterations)
        period = (opts.period_ms or DEFAULT_PERIOD_MS) / 1e3
        cfg = UpConfig(plan=plan, run=run, out=out, agents=trial.scenario.n_agents, listen=listen, period_s=period, wait_timeout_s=opts.wait_timeout_s, progress=False)
    t0 = time.monotonic()
    res = run_up(cfg)
    if res.code not in (EXIT_OK, EXIT_PLAN_FAILED) or res.summary is None:
        raise RuntimeError(f"trial {trial.key}: the swarm up tree failed ({res.reason}); logs in {out}")
    if not opts.keep_recordings:
        (out / "run.mcap").unlink(missing_ok=True)
    s = dict(res.summary)
    s.setdefault("timings", {})
    s["timings"] = {**s["timings"], "wall_s": s["timings"].get("wall_s") or time.monotonic() - t0}
    return s
