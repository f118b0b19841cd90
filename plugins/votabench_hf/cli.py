"""``votabench tiny-model``: build a tiny random checkpoint (for tests, smoke runs and the trainer)."""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import typer


class TinyKind(str, Enum):
    text = "text"
    vlm = "vlm"


def register(app: typer.Typer) -> None:
    @app.command("tiny-model")
    def tiny_model(
        kind: TinyKind = typer.Argument(
            ..., help="text: Qwen2 causal LM; vlm: Qwen2-VL with image processor"
        ),
        out: Path = typer.Option(..., "--out", help="directory to write the checkpoint to"),
        seed: int = typer.Option(0, help="seed of the random weights"),
        size: str = typer.Option(
            "tiny", help="tiny (tests), small (~1 M), medium (~3.5 M) or large (~10 M parameters)"
        ),
        answer: str | None = typer.Option(
            None, help="fix the greedy answer to this text (\\n for newlines), for end-to-end smoke runs"
        ),
    ) -> None:
        """Build a tiny randomly initialised checkpoint from configs (no downloads) and save it to --out."""
        from votabench.cli.options import out_dir

        out_dir(out)
        try:
            from votabench_hf import tiny
            from votabench_hf.quiet import quiet_transformers
        except ImportError as e:  # pragma: no cover - depends on the installed extras
            typer.echo(
                f"`votabench tiny-model` needs the [hf] extra (pip install 'votabench[hf]'): {e}", err=True
            )
            raise typer.Exit(2) from None
        if size not in tiny.SIZES:
            raise typer.BadParameter(f"unknown size {size!r}; use one of {', '.join(tiny.SIZES)}")
        build = tiny.build_tiny_text_model if kind is TinyKind.text else tiny.build_tiny_vlm
        fixed = answer.replace("\\n", "\n") if answer is not None else None
        with quiet_transformers():
            path = build(out, seed=seed, answer=fixed, size=size)
        card = (path / "votabench_tiny.json").read_text()
        typer.echo(f"wrote tiny {kind.value} model to {path}\n{card.strip()}")
