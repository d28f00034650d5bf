"""The `swarm` command line: one module per command group, registered on one typer app."""

from __future__ import annotations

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


class SwarmGroup(_FlagsWithoutMetavar, TyperGroup):
    pass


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


def _register() -> None:
    """Every command, from its module (imported here, so `swarm --help` lists them all)."""
    from swarm.cli import bench, experiment, plan, plugins, record, up

    if app.registered_commands:
        return  # main() called again in the same process (tests)
    for m in (plan, up, record, experiment, bench, plugins):
        m.register(app)
    for info in app.registered_commands:
        if info.cls in (None, TyperCommand):
            info.cls = SwarmCommand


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
    _register()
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
