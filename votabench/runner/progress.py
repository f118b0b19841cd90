"""A rich progress bar with the running success rate (stderr; stdout keeps only the results table)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from votabench.runs.records import EpisodeRecord


@contextlib.contextmanager
def _progress(enabled: bool, total: int, done: int) -> Iterator[Callable[[EpisodeRecord], None]]:
    """A rich progress bar with the running success rate; a no-op callback when disabled."""
    if not enabled:
        yield lambda rec: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    counts = {"n": 0, "ok": 0, "crashed": 0}
    with Progress(
        TextColumn("[bold]eval"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("SR {task.fields[sr]}  crashed {task.fields[crashed]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),  # stdout keeps only the results table
        transient=False,
    ) as prog:
        task = prog.add_task("eval", total=total, completed=done, sr="–", crashed=0)

        def update(rec: EpisodeRecord) -> None:
            counts["n"] += 1
            counts["ok"] += rec.success
            counts["crashed"] += rec.error is not None
            prog.update(
                task, advance=1, sr=f"{100 * counts['ok'] / counts['n']:.1f}%", crashed=counts["crashed"]
            )

        yield update
