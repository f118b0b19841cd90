"""``votabench cache stats|clear``: the cache of model calls (``--cache DIR``, ``$VOTABENCH_CACHE``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from votabench.errors import VotabenchError

cache_app = typer.Typer(
    name="cache",
    help="The cache of model calls (eval --cache DIR, $VOTABENCH_CACHE): what it holds, and clearing it.",
    no_args_is_help=True,
)

DirOption = Annotated[
    Path | None,
    typer.Option("--cache", help="The cache directory; default $VOTABENCH_CACHE."),
]


def register(app: typer.Typer) -> None:
    app.add_typer(cache_app)


def _directory(cache: Path | None) -> Path:
    from votabench.policies.cache import ENV, active_dir

    where = cache or active_dir()
    if where is None:
        raise VotabenchError(f"no cache directory: pass --cache DIR or set ${ENV}")
    if where.exists() and not where.is_dir():
        raise VotabenchError(f"{where} is not a directory")
    return where


@cache_app.command("stats")
def stats_cmd(cache: DirOption = None) -> None:
    """Answers stored, answers served, size on disk, per model."""
    from rich.console import Console
    from rich.table import Table

    from votabench.policies.cache import CallCache

    where = _directory(cache)
    s = CallCache(where).stats()
    console = Console()
    console.print(
        f"{where}: {s.entries} stored answers, {s.hits} served from the cache, {s.size_bytes / 1e6:.2f} MB",
        soft_wrap=True,
    )
    if s.by_model:
        table = Table("kind", "model", "answers", "served")
        for m in s.by_model:
            table.add_row(m.kind, m.model, str(m.entries), str(m.hits))
        console.print(table)


@cache_app.command("clear")
def clear_cmd(
    cache: DirOption = None,
    model: Annotated[
        str | None, typer.Option(help="Only the answers of this model, as `cache stats` names it.")
    ] = None,
) -> None:
    """Delete the stored answers (all, or one model's)."""
    from votabench.policies.cache import CallCache

    where = _directory(cache)
    n = CallCache(where).clear(model=model)
    typer.echo(f"{where}: {n} stored answers deleted")
