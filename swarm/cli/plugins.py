"""`swarm plugins`: every registered name by kind, where it comes from, and what is wrong with any
plug-in that cannot serve (swarm/core/registry.py)."""

from __future__ import annotations

import typer
from swarm.core import registry

__all__ = ["plugins", "register"]


def plugins(
    load: bool = typer.Option(False, "--load", help="Also import every plug-in's factory (the listing alone imports nothing)."),
) -> int:
    """List the policies, scenarios, models and solvers a run may name, with their distributions."""

    bad = 0
    for kind in registry.KINDS:
        typer.echo(f"{kind} ({registry.GROUPS[kind]}):")
        for name in registry.names(kind):
            e = registry.entry(kind, name)
            what = e.meta.get("summary") or (e.target if isinstance(e.target, str) else getattr(e.target, "__qualname__", ""))
            line = f"  {name:<22} {e.dist:<16} {what}"
            if load and not e.builtin:
                try:
                    e.load()
                except registry.PluginError as err:
                    line, bad = f"  {name:<22} {e.dist:<16} BROKEN: {err}", bad + 1
            typer.echo(line)
    for p in registry.problems():
        typer.echo(f"error: {p}", err=True)
        bad += 1
    return 2 if bad else 0


def register(app: typer.Typer) -> None:
    app.command("plugins")(plugins)
