"""``votabench report RUN_DIR``: a markdown report with plots and trajectory strips for one run."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer


def register(app: typer.Typer) -> None:
    app.command("report")(report_cmd)


def report_cmd(
    run_dirs: Annotated[
        list[Path],
        typer.Argument(help="Run directories written by `votabench eval`; several ones are also compared."),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", help="Where to write. Default: RUN_DIR/report (required for several runs)."
        ),
    ] = None,
    trajectories: Annotated[
        int, typer.Option(min=0, help="How many episodes get a trajectory strip of rendered observations.")
    ] = 4,
    plots: Annotated[
        bool, typer.Option(help="Draw the PNG plots (needs the plots extra: matplotlib).")
    ] = True,
) -> None:
    """Write report.md, SR/PL and step-outcome plots, the error analysis and trajectory strips.

    With several run directories, each gets its report under OUT/<run name>/ and OUT/comparison.md puts
    them side by side (one SR/PL row and one error-table column per run).
    """
    from rich.console import Console

    from votabench.cli.failures import is_user_os_error, os_message
    from votabench.report import ReportError, build_comparison, build_report
    from votabench.scoring import metrics
    from votabench.scoring.compare import wilson_line
    from votabench.wording import plural

    console, log = Console(), Console(stderr=True)  # the table on stdout; status, notes, hints on stderr
    if len(run_dirs) > 1:
        if out is None:
            raise typer.BadParameter("give --out DIR to compare several runs", param_hint="--out")
        with log.status(f"Reporting on {len(run_dirs)} runs …"):
            path, results = build_comparison(run_dirs, out, n_trajectories=trajectories, plots=plots)
        rows = [(r.name, r.summary) for r in results]
        console.print(metrics.rich_table(rows, title=f"{len(results)} runs"))
        for r in results:
            _print_notes(log, r)
        log.print(f"[green]wrote[/] {path} and {plural(len(results), 'report')}")
        return
    try:
        with log.status(f"Reporting on {run_dirs[0]} …"):
            res = build_report(run_dirs[0], out, n_trajectories=trajectories, plots=plots)
    except OSError as e:
        if out is not None or not is_user_os_error(e):
            raise
        # e.g. a read-only run folder: the report can go elsewhere
        raise ReportError(f"cannot write the report: {os_message(e)}; give --out DIR") from e
    n, n_selected = res.summary["n_episodes"], res.summary.get("n_selected")
    count = f"{n} of {n_selected} episodes (partial run)" if n_selected not in (None, n) else f"{n} episodes"
    title = f"{res.name}: {count}"
    console.print(metrics.rich_table(res.summary, name=res.name, title=title))
    log.print(metrics.counts_line(res.summary))
    log.print(wilson_line(res.summary))
    _print_notes(log, res)
    log.print(  # soft_wrap: a long path stays one line, to copy as it is
        f"[green]wrote[/] {res.markdown} ({plural(len(res.plots), 'plot')}, "
        f"{plural(len(res.trajectories), 'trajectory strip')})",
        soft_wrap=True,
    )


def _print_notes(console: Any, res: Any) -> None:
    """The run's error-table line and its warnings."""
    from votabench.scoring.analysis import CATEGORIES, CATEGORY_TITLES

    errs = ", ".join(f"{CATEGORY_TITLES[c]} {res.analysis['episodes_with'][c]}" for c in CATEGORIES)
    console.print(f"{res.name}: error analysis of {res.analysis['n_failed']} failed episodes: {errs}")
    from rich.console import Console

    err = Console(stderr=True, soft_wrap=True)  # warnings on stderr, one line each: stdout keeps the tables
    for w in res.warnings:
        err.print(f"[yellow]warning[/] ({res.name}): {w}")
