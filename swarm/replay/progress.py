"""Progress bars of the commands that read or render a whole recording.

A bar is drawn on stderr, and only when stderr is a terminal: output that is piped, captured or
parsed (`swarm inspect --json`, the tests) stays exactly what it was. `progress_bar` yields the
callback the readers take, `update(done, total)`; the bar appears on its first call, so a command
that never reports (inspect on a finished file, which reads no messages) draws nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["Update", "progress_bar"]

Update = Callable[[int, int | None], None]


class _Bar:
    def __init__(self, description: str, unit: str, console) -> None:
        self.description, self.unit, self.console = description, unit, console
        self._progress = None
        self._task = None

    def __call__(self, done: int, total: int | None) -> None:
        if self._progress is None:
            self._start()
        self._progress.update(self._task, completed=done, total=total)

    def _start(self) -> None:
        from rich.progress import (
            BarColumn,
            DownloadColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        count = DownloadColumn() if self.unit == "bytes" else MofNCompleteColumn()
        cols = [TextColumn("{task.description}"), BarColumn(), count] + ([] if self.unit == "bytes" else [TextColumn(self.unit)])
        self._progress = Progress(*cols, TimeElapsedColumn(), TimeRemainingColumn(), console=self.console, transient=True)
        self._progress.start()
        self._task = self._progress.add_task(self.description, total=None)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()


def _ignore(done: int, total: int | None) -> None:
    return None


@contextmanager
def progress_bar(description: str, unit: str = "messages") -> Iterator[Update]:
    """`update(done, total)` for a reader: a rich bar on a terminal, nothing otherwise. `unit`:
    "bytes" (shown as sizes) or what is counted (messages, frames, figures)."""
    from rich.console import Console

    console = Console(stderr=True)
    if not console.is_terminal:
        yield _ignore
        return
    bar = _Bar(description, unit, console)
    try:
        yield bar
    finally:
        bar.close()
