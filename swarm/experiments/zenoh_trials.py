"""Experiment trials through the real multi-process system (`--transport zenoh`): one `swarm up`
tree per trial on its own loopback port, the same configuration as the in-process trial.

Each trial's recording, summary.json and logs stay in `<out>/runs/<trial>/` (or only the
summary with `keep_recordings=False`), so a result can be opened and checked afterwards.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path

from sim.scenarios.mpc import default_agents
from swarm.core.limits import check_number
from swarm.core.transport import free_loopback_port
from swarm.deploy import DEFAULT_MPC_PERIOD_MS, DEFAULT_PERIOD_MS, EXIT_OK, EXIT_PLAN_FAILED, UpConfig, run_up
from swarm.run.spec import RecedingHorizon, RunSpec

__all__ = ["TRANSPORTS", "ZenohOptions", "up_trial_summary"]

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
        if self.period_ms is not None:
            check_number("--period-ms", self.period_ms, 0.0, lo_open=True, unit="ms")


def _run_id(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_\-]", "_", key)[:64]


def up_trial_summary(key: str, opts: ZenohOptions, schedule) -> dict:
    """Run one trial's schedule (OneShot or RecedingHorizon), built exactly as for the in-process
    engine, as a `swarm up` tree; its summary.

    A tree that fails (a process died, a timeout) raises: a trial that did not run is not a
    failed trial, and must not enter the table as one.
    """

    run = _run_id(key)
    out = opts.root / "runs" / run
    receding = isinstance(schedule, RecedingHorizon)
    period_ms = opts.period_ms or (DEFAULT_MPC_PERIOD_MS if receding else DEFAULT_PERIOD_MS)
    if receding and schedule.n_agents is None:  # the trial's scenario default, as run_mpc takes it
        schedule = replace(schedule, n_agents=default_agents(schedule.scenario))
    agents = schedule.n_agents if receding else schedule.scenario.n_agents
    cfg = UpConfig(spec=RunSpec(schedule), run=run, out=out, agents=agents, listen=f"tcp/127.0.0.1:{free_loopback_port()}",
                   period_s=period_ms / 1e3, wait_timeout_s=opts.wait_timeout_s, progress=False)
    res = run_up(cfg)
    if res.code not in (EXIT_OK, EXIT_PLAN_FAILED) or res.summary is None:
        raise RuntimeError(f"trial {key}: the swarm up tree failed ({res.reason}); logs in {out}")
    if not opts.keep_recordings:
        (out / "run.mcap").unlink(missing_ok=True)
    return res.summary
