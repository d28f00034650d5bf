"""`swarm host`: another machine's part of a run across hosts, as `swarm up --hosts` prints it."""

from __future__ import annotations

from pathlib import Path

import typer

from swarm.cli.params import PANEL_NETWORK, PANEL_OUTPUT, PANEL_RUNTIME, PANEL_SECURITY
from swarm.core.limits import MAX_AGENTS, MAX_WAIT_S, SEED_MAX, SEED_WHY, check_int, check_number

__all__ = ["host", "register"]


def host(
    connect: str = typer.Option(..., "--connect", metavar="tcp/HOST:PORT", rich_help_panel=PANEL_NETWORK, help="The head's router (the endpoint in the command swarm up printed)."),
    run: str = typer.Option(..., "--run", rich_help_panel=PANEL_NETWORK, help="The run id."),
    name: str = typer.Option(..., "--name", rich_help_panel=PANEL_NETWORK, help="This host's name in the run (h1, h2, ...)."),
    ids: str = typer.Option(..., "--ids", metavar="A-B", rich_help_panel=PANEL_RUNTIME, help="The agent ids this host runs, e.g. 4-7."),
    delay_prob: float = typer.Option(0.0, "--delay-prob", rich_help_panel=PANEL_NETWORK, help="The run's delay model (as printed): its proxy shard decides for this host's agents."),
    max_delay: int = typer.Option(2, "--max-delay", rich_help_panel=PANEL_NETWORK, help="The run's largest delay in iterations."),
    drop_prob: float = typer.Option(0.0, "--drop-prob", rich_help_panel=PANEL_NETWORK, help="The run's drop probability."),
    seed: int = typer.Option(0, "--seed", rich_help_panel=PANEL_NETWORK, help="The run's seed."),
    listen: str | None = typer.Option(None, "--listen", metavar="tcp/HOST:PORT", rich_help_panel=PANEL_NETWORK, help="This host's router, for its own processes (default: a free loopback port)."),
    key: str | None = typer.Option(None, "--key", metavar="HEX", rich_help_panel=PANEL_SECURITY, help="The run's key (in the printed command; or set SWARM_RUN_KEY)."),
    record: bool = typer.Option(True, "--record/--no-record", rich_help_panel=PANEL_OUTPUT, help="Record this host's agents' messages (OUT/<name>.mcap, for swarm merge)."),
    out: Path | None = typer.Option(None, "--out", "-o", rich_help_panel=PANEL_OUTPUT, help="Folder for the recording and the logs (default recordings/<run>-<name>)."),
    wait_timeout: float = typer.Option(600.0, "--wait-timeout", rich_help_panel=PANEL_RUNTIME, help="Seconds to wait for the head (> 0)."),
) -> None:
    """Run this machine's part of a `swarm up --hosts` run: a router peered with the head's, a proxy and a recorder shard, and its agents."""
    from bridge.delay import DelayConfig
    from swarm.core.keys import ids_option
    from swarm.core.lifecycle import init_zenoh_log
    from swarm.core.seal import RunKey, key_from_env
    from swarm.deploy.host import HostConfig, run_host

    agent_ids = ids_option("--ids", ids)
    for i in agent_ids:
        check_int("--ids", i, 0, MAX_AGENTS - 1, "(agent ids of the run)")
    check_number("--delay-prob", delay_prob, 0.0, 1.0)
    check_number("--drop-prob", drop_prob, 0.0, 1.0)
    check_int("--seed", seed, 0, SEED_MAX, SEED_WHY)
    check_number("--wait-timeout", wait_timeout, 0.0, MAX_WAIT_S, lo_open=True, unit="s")
    seal = RunKey.from_hex(key) if key is not None else key_from_env()
    cfg = HostConfig(connect=connect, run=run, name=name, ids=tuple(agent_ids), delay=DelayConfig(delay_prob, max_delay, drop_prob, seed),
                     out=out or Path("recordings") / f"{run}-{name}", key=seal, listen=listen, record=record, wait_timeout_s=wait_timeout,
                     say=lambda s: typer.echo(s, err=s.startswith("error:")))
    cfg.out.mkdir(parents=True, exist_ok=True)
    init_zenoh_log(terminal=True)
    raise typer.Exit(run_host(cfg))


def register(app: typer.Typer) -> None:
    app.command("host")(host)
