"""``votabench train sft|dpo|d2po``: the paper's presets by default, every option overridable.

Imports nothing heavy at import time (the ``votabench`` command loads this module on every start);
torch and transformers load when a training command runs.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from votabench_d2po.options import PRESETS, LoraOptions, help_of

if TYPE_CHECKING:
    from rich.table import Table


def _options(
    model: str,
    data: Path,
    out: Path,
    max_steps: int | None,
    epochs: float | None,
    lr: float | None,
    batch_size: int | None,
    micro_batch_size: int | None,
    grad_accum: int | None,
    max_length: int | None,
    truncation: str | None,
    bf16: bool,
    gradient_checkpointing: bool,
    lora: bool,
    lora_r: int,
    lora_alpha: int,
    seed: int | None,
    logging_steps: int | None,
    save_steps: int | None,
    strict_data: bool,
    report_to: str | None,
    no_progress: bool,
) -> dict[str, Any]:
    opts: dict[str, Any] = {
        "max_steps": max_steps,
        "epochs": epochs,
        "learning_rate": lr,
        "batch_size": batch_size,
        "micro_batch_size": micro_batch_size,
        "grad_accum": grad_accum,
        "max_length": max_length,
        "truncation": truncation,
        "seed": seed,
        "logging_steps": logging_steps,
        "save_steps": save_steps,
        "report_to": report_to,
    }
    opts = {k: v for k, v in opts.items() if v is not None}
    opts.update(bf16=bf16, gradient_checkpointing=gradient_checkpointing, strict_data=strict_data)
    opts["show_progress"] = not no_progress
    if lora:
        opts["lora"] = LoraOptions(r=lora_r, alpha=lora_alpha)
    return opts


def _run(
    method: str,
    model: str,
    data: Path,
    out: Path,
    resume: str | None,
    opts: dict[str, Any],
    overwrite: bool = False,
    allow_download: bool = False,
) -> None:
    from rich.console import Console

    from votabench_d2po.api import train
    from votabench_d2po.config import preset
    from votabench_d2po.rundir import Interrupted

    console = Console(stderr=True)
    cfg = preset(method).replace(**opts)
    resume_arg: bool | str | None = None
    if resume is not None:
        resume_arg = True if resume in ("", "last") else resume
    hint = f"rerun the same command with --resume last (or --resume {out}/checkpoint-N) to continue"
    try:
        with _one_writer(out):
            result = train(
                method, model, data, out, cfg, resume_arg, overwrite=overwrite, allow_download=allow_download
            )
    except KeyboardInterrupt:  # a second Ctrl-C: stopped at once, the last saved checkpoint resumes
        console.print(f"[yellow]stopped[/]: {hint}", soft_wrap=True)
        raise typer.Exit(130) from None
    except Interrupted as e:  # before the first step: nothing to resume
        console.print(f"[yellow]interrupted[/]: {e}", soft_wrap=True)
        raise typer.Exit(130) from None
    if result.interrupted:
        console.print(
            f"[yellow]interrupted[/] at step {result.global_step} of {result.max_steps}: saved "
            f"{result.checkpoint}; {hint}",
            soft_wrap=True,
        )
        raise typer.Exit(130)
    console.print(f"[bold]data[/bold]: {result.report.summary()}")
    for ex in result.report.examples[:5]:
        console.print(f"  skipped {ex}")
    console.print(metrics_table(result.metrics, result.log_history))
    console.print(
        f"[bold green]saved[/bold green] {result.out_dir} (loads by path with AutoModel / --policy hf)"
    )


@contextlib.contextmanager
def _one_writer(out: Path) -> Iterator[None]:
    """The run directory's exclusive lock (``OUT/.lock``), held by the main process only: the ranks of one
    ``accelerate launch`` share the directory, a second training on it is refused naming the holder. A
    training that fails before writing anything leaves no folder behind (the lock made it)."""
    from votabench.runs.rundir_lock import LOCK_NAME, dir_lock

    if os.environ.get("RANK", "0") != "0":
        yield
        return
    new = not out.exists()
    try:
        with dir_lock(out, "train"):
            yield
    finally:
        if new and out.is_dir() and [p.name for p in out.iterdir()] == [LOCK_NAME]:
            with contextlib.suppress(OSError):
                (out / LOCK_NAME).unlink()
                out.rmdir()


METRIC_ROWS = (
    "pair_loss",
    "rewards/chosen",
    "rewards/rejected",
    "rewards/margins",
    "rewards/accuracies",
    "nll_per_token",
)


def metrics_table(last: dict[str, float], history: list[dict[str, Any]]) -> Table:
    """The last logged step's metrics, overall and per kind (action / state)."""
    from rich.table import Table

    step = next((h.get("step") for h in reversed(history) if "loss" in h), "?")
    t = Table(
        title=f"last logged step ({step}): loss {last.get('loss', float('nan')):.4f}", title_justify="left"
    )
    for col in ("metric", "all", "action", "state"):
        t.add_column(col, justify="left" if col == "metric" else "right")
    for name in METRIC_ROWS:
        if name not in last:
            continue
        cells = [last.get(k) for k in (name, f"{name}/action", f"{name}/state")]
        t.add_row(name, *("" if v is None else f"{v:.4f}" for v in cells))
    return t


def register(app: typer.Typer) -> None:
    train_app = typer.Typer(
        help="Train a planner: SFT, DPO (action pairs) or D²PO (action + λ·state pairs).",
        no_args_is_help=True,
    )

    common = {
        "model": typer.Option(
            ..., "--model", help="Base checkpoint directory (or a hub id in the local cache)."
        ),
        "data": typer.Option(..., "--data", help="Data directory (*.jsonl + images) or one JSONL file."),
        "out": typer.Option(..., "--out", help="Output directory: checkpoints, metrics.jsonl, final model."),
    }

    def make(method: str) -> Callable[..., None]:
        defaults = PRESETS[method].defaults()
        doc = (
            f"{PRESETS[method].doc}. Defaults: lr {defaults['learning_rate']:g}, {defaults['epochs']:g} "
            f"epoch(s), batch {defaults['batch_size']}."
        )

        # Options of the preference methods stay accepted (to give a clear error) but leave help they
        # do not apply to: sft shows no DPO options, dpo no D²PO-only ones, dpo/d2po no SFT-only one.
        not_pref, not_d2po = method == "sft", method != "d2po"

        def command(
            model: str = common["model"],
            data: Path = common["data"],
            out: Path = common["out"],
            max_steps: int | None = typer.Option(None, help=help_of("max_steps")),
            epochs: float | None = typer.Option(None, help=help_of("epochs")),
            lr: float | None = typer.Option(None, "--lr", help=help_of("learning_rate")),
            batch_size: int | None = typer.Option(None, help=help_of("batch_size")),
            micro_batch_size: int | None = typer.Option(None, help=help_of("micro_batch_size")),
            grad_accum: int | None = typer.Option(None, help=help_of("grad_accum")),
            max_length: int | None = typer.Option(None, help=help_of("max_length")),
            truncation: str | None = typer.Option(None, help=help_of("truncation")),
            beta: float | None = typer.Option(None, help=help_of("beta"), hidden=not_pref),
            lam: float | None = typer.Option(None, "--lambda", help=help_of("lam"), hidden=not_d2po),
            loss_mode: str | None = typer.Option(None, help=help_of("loss_mode"), hidden=not_d2po),
            state_per_batch: int | None = typer.Option(
                None, help=help_of("state_per_batch"), hidden=not_d2po
            ),
            state_length_norm: bool = typer.Option(False, help=help_of("state_length_norm"), hidden=not_d2po),
            reference: str | None = typer.Option(None, help=help_of("reference"), hidden=not_pref),
            sft_target: str | None = typer.Option(None, help=help_of("sft_target"), hidden=method != "sft"),
            bf16: bool = typer.Option(False, help=help_of("bf16")),
            gradient_checkpointing: bool = typer.Option(False, help=help_of("gradient_checkpointing")),
            lora: bool = typer.Option(False, help=help_of("lora")),
            lora_r: int = typer.Option(LoraOptions.r, help=help_of("r")),
            lora_alpha: int = typer.Option(LoraOptions.alpha, help=help_of("alpha")),
            seed: int | None = typer.Option(None, help=help_of("seed")),
            logging_steps: int | None = typer.Option(None, help=help_of("logging_steps")),
            save_steps: int | None = typer.Option(None, help=help_of("save_steps")),
            resume: str | None = typer.Option(
                None, help="Resume: a checkpoint directory, or 'last' for the newest complete one in --out."
            ),
            overwrite: bool = typer.Option(False, help="Replace the run already in --out."),
            allow_download: bool = typer.Option(
                False, help="Download --model from the Hugging Face hub if it is not a local directory."
            ),
            strict_data: bool = typer.Option(False, help=help_of("strict_data")),
            report_to: str | None = typer.Option(None, help=help_of("report_to")),
            no_progress: bool = typer.Option(False, "--no-progress", help="No progress bar."),
        ) -> None:
            from votabench.cli import options as check

            check.model_dir(model)  # bad paths: one line, before torch loads
            check.out_dir(out)
            check.resume_checkpoint(resume)
            opts = _options(
                model, data, out, max_steps, epochs, lr, batch_size, micro_batch_size, grad_accum, max_length,
                truncation, bf16, gradient_checkpointing, lora, lora_r, lora_alpha, seed, logging_steps,
                save_steps, strict_data, report_to, no_progress,
            )  # fmt: skip
            pref = {"beta": beta, "lam": lam, "loss_mode": loss_mode, "state_per_batch": state_per_batch}
            pref["reference"] = reference
            pref["state_length_norm"] = state_length_norm or None  # given: True
            pref = {k: v for k, v in pref.items() if v is not None}
            if method == "sft" and pref:
                raise typer.BadParameter(f"{', '.join(pref)} apply to dpo/d2po only")
            if method == "dpo" and ({"lam", "state_per_batch", "state_length_norm"} & set(pref)):
                raise typer.BadParameter(
                    "dpo uses action pairs only; --lambda/--state-per-batch/--state-length-norm are for d2po"
                )
            if method != "sft" and sft_target is not None:
                raise typer.BadParameter(f"--sft-target applies to sft only; {method} trains on pairs")
            if sft_target is not None:
                opts["sft_target"] = sft_target
            _run(method, model, data, out, resume, {**opts, **pref}, overwrite, allow_download)

        command.__doc__ = doc
        return command

    for method in ("sft", "dpo", "d2po"):
        train_app.command(method)(make(method))
    app.add_typer(train_app, name="train")
