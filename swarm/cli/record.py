"""`swarm inspect`, `swarm recover`, `swarm merge`, `swarm replay`: working with recordings (registered into swarm/cli/__init__.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from swarm.cli import _cx
from swarm.core.errors import ConfigError
from swarm.core.limits import PORT_MAX, check_number, is_int
from swarm.core.errors import RecordingError
from swarm.core.lifecycle import ShutdownFlag, init_zenoh_log
from swarm.core.transport import check_endpoint
from swarm.recorder.log import is_receding_recording, read_log
from swarm.recorder.reader import open_recording
from swarm.recorder.recover import recover_run
from swarm.recorder.summary import summarize, summary_differences
from swarm.recorder.viewer import check_serve
from swarm.replay.inspect import format_report, inspect_recording, needs_scan
from swarm.replay.plots import write_plots
from swarm.replay.progress import progress_bar
from swarm.replay.render import render_gif
from swarm.replay.republish import republish as do_republish
from swarm.replay.serve import serve_recording
from swarm.replay.view import RunView

__all__ = ["inspect", "merge", "recover", "register", "replay"]


def inspect(
    file: Path = typer.Argument(..., metavar="FILE", help="A recording (run.mcap)."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
    all_channels: bool = typer.Option(False, "--all-channels", help="List every channel, not one line per key pattern."),
) -> None:
    """Channels, message counts per kind, duration, run config, seed and success of a recording, from its
    summary section (a file without one, cut by a kill, is read through).

    Exit code 2 for a file that is no finished recording of a run, as `swarm replay` gives for it:
    one cut short (after its report of what it read), damaged, or holding no run."""

    with progress_bar("reading (no summary section)" if needs_scan(file) else "reading", "bytes") as bar:
        r = inspect_recording(file, bar)
    typer.echo(json.dumps(r, indent=2) if as_json else format_report(r, all_channels))
    if r.get("unreadable"):
        raise RecordingError(r["unreadable"])


def recover(
    file: Path = typer.Argument(..., metavar="FILE", help="An MCAP file whose writer was killed."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Where to write the rebuilt file (default FILE.recovered.mcap beside it)."),
) -> None:
    """Rebuild a finished MCAP from a cut one: every completed chunk is kept.

    The continuation files of restarted recorders (FILE.1.mcap, ...) are rebuilt with it (OUT.1.mcap, ...)."""

    with progress_bar("recovering", "bytes") as bar:
        results = recover_run(file, out, bar)
    for r in results:
        state = "was already finished" if r.was_finished else f"torn tail of {r.bytes_lost} bytes dropped"
        if r.damaged_chunks:
            state += f"; {r.damaged_chunks} damaged chunk{'s' if r.damaged_chunks > 1 else ''} skipped" + (f", and {r.orphaned} later messages of the channels declared in them" if r.orphaned else "")
        typer.echo(f"recovered {r.messages} messages in {r.chunks} chunks on {r.channels} channels ({state}) -> {r.out}")


def _check_window(t_from: float | None, t_to: float | None) -> None:
    if t_from is not None:
        check_number("--from", t_from, 0.0, unit="s", why="from the start of the recording")
    if t_to is not None:
        check_number("--to", t_to, t_from or 0.0, lo_open=True, unit="s", why="from the start of the recording" + (" (after --from)" if t_from else ""))


def _window(rec, t_from: float | None, t_to: float | None) -> tuple[int | None, int | None]:
    """The recording's log-time window of --from / --to (checked by _check_window), in ns."""
    lo = None if t_from is None else rec.start_ns + int(t_from * 1e9)
    hi = None if t_to is None else rec.start_ns + int(t_to * 1e9)
    return lo, hi


def _say_skipped(skipped) -> None:
    if skipped:
        typer.echo(f"skipped {sum(skipped.values())} recorded messages that do not decode or make no sense for the run: " + ", ".join(f"{k} {v}" for k, v in sorted(skipped.items())), err=True)


def replay(
    file: Path = typer.Argument(..., metavar="FILE", help="A recording (run.mcap)."),
    plot: Path | None = typer.Option(None, "--plot", help="Write the figures (PNG) into this folder."),
    render: Path | None = typer.Option(None, "--render", help="Write an animated GIF of the run here."),
    republish: bool = typer.Option(False, "--republish", help="Publish the recorded messages on Zenoh again, on their original keys."),
    connect: str = typer.Option("tcp/127.0.0.1:7447", "--connect", help="Router to republish to, tcp/HOST:PORT."),
    speed: float = typer.Option(1.0, "--speed", help="Speed of --republish and --foxglove (> 0): 1 = recorded timing, 10 = ten times faster."),
    t_from: float | None = typer.Option(None, "--from", help="Start at this many seconds into the recording."),
    t_to: float | None = typer.Option(None, "--to", help="End at this many seconds into the recording."),
    summary: bool = typer.Option(False, "--summary", help="Recompute summary.json from the recording alone and print it."),
    summary_out: Path | None = typer.Option(None, "--summary-out", help="Write the recomputed summary here instead of printing it."),
    foxglove: bool = typer.Option(False, "--foxglove/--no-foxglove", help="Serve the recording's /viz channels over the Foxglove WebSocket protocol, by log time at --speed (Foxglove: Open connection -> ws://localhost:8765); starts when a client subscribes."),
    foxglove_port: int = typer.Option(8765, "--foxglove-port", help="Port of --foxglove (1..65535)."),
    foxglove_host: str = typer.Option("127.0.0.1", "--foxglove-host", help="Address --foxglove listens on (0.0.0.0: every interface)."),
) -> None:
    """Re-plot, re-render, re-publish, re-summarise or re-view (Foxglove) a recording."""

    if not (plot or render or republish or summary or summary_out or foxglove):
        raise _cx.UsageError("say what to do with the recording: --plot DIR, --render FILE.gif, --republish, --summary and/or --foxglove")
    check_number("--speed", speed, 0.0, lo_open=True)
    if not (is_int(foxglove_port) and 1 <= foxglove_port <= PORT_MAX):
        raise ConfigError("--foxglove-port", foxglove_port, f"a TCP port in 1..{PORT_MAX}")
    _check_window(t_from, t_to)
    rec = open_recording(file)
    lo, hi = _window(rec, t_from, t_to)
    if render is not None and render.suffix.lower() != ".gif":
        raise ConfigError("--render", str(render), "a path ending in .gif")
    if republish:
        check_endpoint("--connect", connect)
    if foxglove:
        check_serve(foxglove_host, foxglove_port)
        if not rec.viz_channels():
            raise ConfigError("--foxglove", True, f"a recording with /viz channels ({file} has none: recorded with --no-viz?)")
    mpc = is_receding_recording(rec)
    if (plot or render) and mpc and rec.record != "all":
        raise ConfigError("--plot" if plot else "--render", str(plot or render), f"a recording made with --record all for an MPC run ({file} was made with --record {rec.record}: no sim/state, no cmd)")
    if summary or summary_out:
        with progress_bar("reading") as bar:
            whole = read_log(file, progress=bar)
        if mpc:
            _say_skipped(whole.skipped)
        s = summarize(whole)
        text = json.dumps(s, indent=2)
        if summary_out:
            summary_out.parent.mkdir(parents=True, exist_ok=True)
            summary_out.write_text(text)
            typer.echo(f"wrote {summary_out}")
        else:
            typer.echo(text)
        live = Path(file).with_name("summary.json")
        if live.exists():
            diff = summary_differences(s, json.loads(live.read_text()))
            typer.echo(f"recomputed summary {'equals' if not diff else 'differs from'} {live}" + (f" in {', '.join(diff)}" if diff else ""), err=True)
    if plot or render:

        with progress_bar("reading") as bar:
            log = read_log(file, lo, hi, progress=bar)
        if mpc and not (summary or summary_out):
            _say_skipped(log.skipped)
        if plot:
            with progress_bar("plotting", "figures") as bar:
                paths = write_plots(log, plot, progress=bar)
            for p in paths:
                typer.echo(f"wrote {p}")
        if render:
            with progress_bar("rendering", "frames") as bar:
                p, n = render_gif(RunView.of_log(log), render, progress=bar)
            typer.echo(f"wrote {p} ({n} frames)")
    if republish:

        init_zenoh_log(terminal=True)  # its lines are not this command's output
        with progress_bar("republishing") as bar:
            r = do_republish(rec, connect, speed, lo, hi, ShutdownFlag(), progress=bar)
        typer.echo(f"republished {r.published} messages on {connect} in {r.wall_s:.2f} s (recorded span {r.recorded_s:.2f} s, speed {speed:g}); skipped {r.skipped} liveliness/visualisation")
    if foxglove:

        with progress_bar("serving") as bar:
            r = serve_recording(rec, foxglove_host, foxglove_port, speed, lo, hi, ShutdownFlag(), say=lambda line: typer.echo(line, err=True), progress=bar)
        state = "" if r.complete else " (cut short)"
        typer.echo(f"served {r.served} /viz messages on {r.url} in {r.wall_s:.2f} s (recorded span {r.recorded_s:.2f} s, speed {speed:g}){state}")


def merge(
    files: list[Path] = typer.Argument(..., metavar="FILE...", help="The shards of one run: the head's run.mcap first, then each host's."),
    out: Path = typer.Option(..., "--out", "-o", help="The merged recording to write."),
) -> None:
    """Merge the recordings of a run across hosts (the head's, then each `swarm host`'s) into one by log time.

    The result reads as a one-host run.mcap: `swarm replay`, `swarm inspect` and `--summary` take it."""
    from swarm.recorder.merge import merge_recordings

    r = merge_recordings(list(files), out)
    typer.echo(f"wrote {r['out']}: {r['messages']} messages from {len(files)} files ({', '.join(str(n) for n in r['by_file'])}), {r['duplicates']} duplicates dropped")


def register(app: typer.Typer) -> None:
    app.command("merge")(merge)
    app.command("inspect")(inspect)
    app.command("recover")(recover)
    app.command("replay")(replay)


if __name__ == "__main__":
    from swarm.cli import main

    sys.exit(main())
