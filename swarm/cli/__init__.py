"""The `swarm` command line: one module per command group, registered on one typer app."""

from __future__ import annotations

import sys

import typer

try:  # typer >= 0.2x vendors click
    from typer._click import exceptions as _cx
except ImportError:  # pragma: no cover - older typer on top of click
    from click import exceptions as _cx

from swarm.core.errors import ConfigError, SwarmError

__all__ = ["app", "main"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Delay-aware distributed multi-robot motion planning (DA-ADMM) and its baselines.",
)



def _register() -> None:
    """Every command, from its module (imported here, so `swarm --help` lists them all)."""
    from swarm.cli import bench, experiment, plan, record, up

    for m in (plan, up, record, experiment, bench):
        m.register(app)


def main(argv: list[str] | None = None) -> int:
    """Entry point: one-line errors with exit code 2 for bad input, never a traceback."""
    _register()
    try:
        rv = app(args=argv, standalone_mode=False, prog_name="swarm")
    except _cx.NoArgsIsHelpError:
        return 0  # typer has printed the help already
    except _cx.UsageError as e:
        typer.echo(f"error: {e.format_message()}", err=True)
        return 2
    except ConfigError as e:
        typer.echo(f"error: {e}", err=True)
        return 2
    except (_cx.Abort if hasattr(_cx, 'Abort') else typer.Abort, typer.Abort):
        typer.echo("aborted", err=True)
        return 130
    except SwarmError as e:
        typer.echo(f"error: {e}", err=True)
        return 1
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())
