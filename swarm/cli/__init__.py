"""The `swarm` command line: one module per command group, loaded when its command is used.

`swarm --help` lists the commands from `COMMANDS` (name, module, function, one line) without
importing a command's module; `swarm up ...` imports swarm/cli/up.py alone. So a command module
imports what it needs at its top, and the listing stays fast (tests/swarm/cli/test_main.py holds
`COMMANDS` to the modules' own docstrings)."""

from __future__ import annotations

import functools
import importlib
import sys

import typer
from typer.core import TyperCommand, TyperGroup

try:  # typer >= 0.2x vendors click
    from typer._click import exceptions as _cx
except ImportError:  # pragma: no cover - older typer on top of click
    from click import exceptions as _cx

from swarm.core.errors import ConfigError, SwarmError

__all__ = ["app", "main", "version"]


class _FlagsWithoutMetavar:
    """A flag takes no value: typer's rich help would show it a `<bool>` metavar all the same."""

    def get_params(self, ctx):
        params = super().get_params(ctx)
        for p in params:
            if getattr(p, "is_flag", False) and p.metavar is None:
                p.metavar = ""
        return params


class SwarmCommand(_FlagsWithoutMetavar, TyperCommand):
    pass


# name -> (module, function, the start of its docstring: what `swarm --help` lists)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "plan": ("swarm.cli.plan", "plan", "Plan in this process: the circle swap once (trajectory optimisation), or one MPC run (--scenario circle|warehouse|drones)."),
    "up": ("swarm.cli.up", "up", "Run a scenario as a real distributed system: router, proxy, recorder, (sim,) one process per agent."),
    "agent": ("swarm.cli.up", "agent", "Join a running `swarm up` as one more agent process, or (--id K, MPC with --on-agent-loss continue) rejoin as lost agent K."),
    "host": ("swarm.cli.host", "host", "Run this machine's part of a `swarm up --hosts` run: a router peered with the head's, a proxy and a recorder shard, and its agents."),
    "replay": ("swarm.cli.record", "replay", "Re-plot, re-render, re-publish, re-summarise or re-view (Foxglove) a recording."),
    "inspect": ("swarm.cli.record", "inspect", "Channels, message counts per kind, duration, run config, seed and success of a recording, from its summary section"),
    "recover": ("swarm.cli.record", "recover", "Rebuild a finished MCAP from a cut one: every completed chunk is kept."),
    "merge": ("swarm.cli.record", "merge", "Merge the recordings of a run across hosts (the head's, then each `swarm host`'s) into one by log time."),
    "experiment": ("swarm.cli.experiment", "experiment", "Run an experiment: every method x condition x seed, resumable, with a report and figures."),
    "bench": ("swarm.cli.bench", "bench", "Print one JSON object of timings measured on this machine."),
    "plugins": ("swarm.cli.plugins", "plugins", "List the policies, scenarios, models and solvers a run may name, with their distributions."),
}


@functools.cache
def _command(name: str):
    """The click command `name`, its module imported now."""
    mod, fn, _ = COMMANDS[name]
    one = typer.Typer()
    one.command(name, cls=SwarmCommand)(getattr(importlib.import_module(mod), fn))
    return typer.main.get_command(one)


class SwarmGroup(_FlagsWithoutMetavar, TyperGroup):
    """The commands of COMMANDS, each loaded when used; the help lists them unloaded."""

    _listing = False

    def list_commands(self, ctx) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx, name: str):
        if name not in COMMANDS:
            return None
        if self._listing:  # a name and a line for the list, no import
            from typer.core import TyperCommand as _Listed

            return _Listed(name, help=COMMANDS[name][2], callback=lambda: None)
        return _command(name)

    def format_help(self, ctx, formatter) -> None:
        self._listing = True
        try:
            return super().format_help(ctx, formatter)
        finally:
            self._listing = False


app = typer.Typer(
    cls=SwarmGroup,
    add_completion=True,
    no_args_is_help=True,
    help="Delay-aware distributed multi-robot motion planning (DA-ADMM) and its baselines.",
)


def version() -> str:
    """The installed package's version (pyproject.toml)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("swarm")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown"


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"swarm {version()}")
        raise typer.Exit(0)


@app.callback()
def _root(
    _version: bool = typer.Option(False, "--version", "-V", callback=_print_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Delay-aware distributed multi-robot motion planning (DA-ADMM) and its baselines."""


def _bad_value(e: _cx.BadParameter) -> str:
    """typer's complaint about an option's value, in the form of every other bad input:
    `--name='value' is invalid: allowed ...` (typer's own message when it cannot be read)."""
    param = e.param
    name = next((o for o in getattr(param, "opts", ()) if o.startswith("--")), None)
    desc = getattr(param, "type_descriptor", None)
    try:
        value = e.__cause__.errors()[0]["input"]  # the validation error typer raised it from
    except (AttributeError, IndexError, KeyError, TypeError):
        return e.format_message()
    if name is None or desc is None:
        return e.format_message()
    if desc.is_choice:
        allowed = "one of " + ", ".join(str(getattr(c, "value", c)) for c in desc.choices)
    elif desc.annotation is int:
        allowed = "an integer"
    elif desc.annotation is float:
        allowed = "a number"
    else:
        return e.format_message()
    return str(ConfigError(name, value, allowed))


def main(argv: list[str] | None = None) -> int:
    """Entry point: one-line errors with exit code 2 for bad input, never a traceback."""
    try:
        rv = app(args=argv, standalone_mode=False, prog_name="swarm")
    except _cx.NoArgsIsHelpError:
        return 0  # typer has printed the help already
    except _cx.BadParameter as e:
        typer.echo(f"error: {_bad_value(e)}", err=True)
        return 2
    except _cx.UsageError as e:
        typer.echo(f"error: {e.format_message()}", err=True)
        return 2
    except ConfigError as e:
        typer.echo(f"error: {e}", err=True)
        return 2
    except (getattr(_cx, "Abort", typer.Abort), typer.Abort):  # click's own Abort under an older typer
        typer.echo("aborted", err=True)
        return 130
    except SwarmError as e:
        typer.echo(f"error: {e}", err=True)
        return 1
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())
