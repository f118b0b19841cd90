"""The ``votabench`` command. Each command group lives in its own module and registers itself.

Core groups are listed here; plugins add theirs through the ``votabench.commands`` entry-point group,
whose value is a ``register(app)`` function. A plugin whose extra is not installed still registers its
command; the command explains which extra to install when run.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

import typer

app = typer.Typer(
    name="votabench",
    help="VoTa-Bench: evaluate, collect preference data for and train embodied task planners.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    add_completion=False,
)

CORE_COMMANDS = (
    "votabench.cli.data",
    "votabench.cli.eval",
    "votabench.cli.report",
    "votabench.cli.view",
    "votabench.cli.compare",
    "votabench.cli.listing",
    "votabench.cli.fidelity",
    "votabench.cli.leaderboard",
    "votabench.cli.cache",
)


@app.callback()
def _name_options_by_flag(ctx: typer.Context) -> None:
    # Errors raised while a command runs name options as flags (--resume); the API's name parameters.
    from votabench.wording import use_cli_words

    ctx.call_on_close(use_cli_words())


def _register_all() -> None:
    for mod in CORE_COMMANDS:
        importlib.import_module(mod).register(app)
    for ep in entry_points(group="votabench.commands"):
        try:
            register = ep.load()
        except ImportError as e:
            _register_missing(ep.name, str(e))
            continue
        register(app)


def _register_missing(name: str, why: str) -> None:
    @app.command(name, help=f"(unavailable: {why})", context_settings={"allow_extra_args": True})
    def _missing() -> None:
        typer.echo(f"`votabench {name}` is unavailable: {why}", err=True)
        raise typer.Exit(2)


_register_all()


def main(argv: list[str] | None = None) -> None:
    """The console entry point: run a command; a user error ends it with one line on stderr."""
    from votabench.cli.failures import run_app
    from votabench.loop.workers import exit_process

    exit_process(run_app(app, argv))  # not an abort while an abandoned policy call still runs


if __name__ == "__main__":
    main()
