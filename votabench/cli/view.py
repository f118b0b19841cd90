"""``votabench view RUN_DIR [RUN_DIR2]``: one self-contained HTML page to browse a run's episodes (or two
runs' side by side), written to a file or served on 127.0.0.1."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

VIEW_FILE = "view.html"


def register(app: typer.Typer) -> None:
    app.command("view")(view_cmd)


def view_cmd(
    run_dirs: Annotated[
        list[Path],
        typer.Argument(help="One run directory from `votabench eval`, or two to see them side by side."),
    ],
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help=f"The HTML file to write. Default: RUN_DIR/{VIEW_FILE} (one run)."),
    ] = None,
    serve: Annotated[
        bool,
        typer.Option("--serve", help="Serve the page on 127.0.0.1 instead of writing it (Ctrl-C stops)."),
    ] = False,
    port: Annotated[
        int, typer.Option(min=0, max=65535, help="The port --serve listens on; 0 picks a free one.")
    ] = 8765,
    observations: Annotated[
        bool,
        typer.Option(
            help="Re-execute each episode on the symbolic backend to show what the model saw before each "
            "step (text or image) and the goal conditions at the end."
        ),
    ] = True,
) -> None:
    """Write (or serve) a page with a filterable, sortable table of the episodes and, per episode, the
    goal, each step's observation, the model's answer, the parsed step, its feedback and the goal
    conditions at the end. It needs no network: everything is inline (docs/viewer.md)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from votabench.cli.failures import is_user_os_error, os_message
    from votabench.report.viewer import LOOPBACK, ViewError, build_page, make_server, write_page

    if serve and out is not None:
        raise typer.BadParameter("give either --out FILE or --serve, not both", param_hint="--serve")
    if len(run_dirs) > 1 and out is None and not serve:
        raise typer.BadParameter("give --out FILE (or --serve) to view two runs", param_hint="--out")
    log = Console(stderr=True)
    columns = (TextColumn("view"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=log, transient=True) as bar:
        task = bar.add_task("episodes", total=None)
        page = build_page(
            run_dirs,
            observations=observations,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
        )
    what = f"{page.n_episodes} episodes of {page.n_runs} run{'s' if page.n_runs > 1 else ''}"
    size = f"{page.size / 1e6:.1f} MB"
    if serve:
        server = make_server(page, port)
        host, bound = server.server_address[:2]
        assert host == LOOPBACK
        typer.echo(f"serving {what} ({size}) on http://{LOOPBACK}:{bound}/ (Ctrl-C stops)")
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        finally:
            server.server_close()
        return
    target = out if out is not None else Path(run_dirs[0]) / VIEW_FILE
    try:
        write_page(page, target)
    except OSError as e:
        if out is not None or not is_user_os_error(e):
            raise
        raise ViewError(f"cannot write the page: {os_message(e)}; give --out FILE") from e
    typer.echo(f"wrote {target} ({what}, {size})")
