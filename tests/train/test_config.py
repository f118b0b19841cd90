"""The trainer config is transformers' ``TrainingArguments``; its fields' help is the CLI's help; its
checks are one-line errors naming the option; the CLI reads the help without importing torch."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest
import typer
from transformers import TrainingArguments
from votabench_d2po.config import DPOConfig, SFTConfig, preset
from votabench_d2po.options import ConfigError, DPOOptions, help_of

from votabench.cli.main import app

# CLI option -> config field whose metadata["help"] it shows
CLI_FIELDS = {
    "max_steps": "max_steps", "epochs": "epochs", "lr": "learning_rate", "batch_size": "batch_size",
    "micro_batch_size": "micro_batch_size", "grad_accum": "grad_accum", "max_length": "max_length",
    "truncation": "truncation", "beta": "beta", "lam": "lam", "loss_mode": "loss_mode",
    "state_per_batch": "state_per_batch", "reference": "reference", "bf16": "bf16",
    "gradient_checkpointing": "gradient_checkpointing", "lora": "lora", "lora_r": "r", "lora_alpha": "alpha",
    "seed": "seed", "logging_steps": "logging_steps", "save_steps": "save_steps",
    "strict_data": "strict_data", "report_to": "report_to",
}  # fmt: skip


def test_the_config_is_the_trainers_arguments_with_the_options_mapped_onto_them():
    cfg = preset("d2po").replace(epochs=2.0, micro_batch_size=2, batch_size=8, lr_scheduler="linear", seed=7)
    assert isinstance(cfg, TrainingArguments) and isinstance(cfg, DPOConfig)
    assert (cfg.num_train_epochs, cfg.per_device_train_batch_size, cfg.data_seed) == (2.0, 2, 7)
    assert str(getattr(cfg.lr_scheduler_type, "value", cfg.lr_scheduler_type)) == "linear"
    assert cfg.remove_unused_columns is False and cfg.beta == 0.1 and cfg.lam == 1.0
    # what a run records: votabench's options as given, not the normalised TrainingArguments fields
    assert cfg.options()["report_to"] == "none" and cfg.options()["save_steps"] is None
    assert set(cfg.options()) == {f.name for f in dataclasses.fields(DPOOptions)}
    args = cfg.training_args("/tmp/run", accum=4, vision=False)
    assert (args.gradient_accumulation_steps, args.output_dir, args.save_steps) == (4, "/tmp/run", 500)
    assert args.lam == cfg.lam  # the Trainer's args are the config itself


def test_every_option_field_has_help_and_the_cli_shows_exactly_it():
    for f in dataclasses.fields(DPOOptions):
        assert f.metadata.get("help"), f.name
    group: Any = typer.main.get_command(app).commands["train"]  # type: ignore[attr-defined]
    for method in ("sft", "dpo", "d2po"):
        params = {p.name: p for p in group.commands[method].params}
        for cli_name, field_name in CLI_FIELDS.items():
            assert params[cli_name].help == help_of(field_name), (method, cli_name)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: DPOConfig(beta=0), "beta must be > 0, got 0"),
        (lambda: DPOConfig(lam=-1), "lam (λ) must be a finite number >= 0, got -1"),
        (lambda: SFTConfig(learning_rate=0), "learning_rate must be > 0, got 0"),
        (lambda: SFTConfig(truncation="cut"), "truncation must be 'skip' or 'prompt_left', not 'cut'"),
        (lambda: preset("sft").replace(bogus=1), "unknown option(s) bogus; see votabench train --help"),
    ],
)
def test_checks_run_in_post_init_as_one_line_errors(make, message):
    with pytest.raises(ConfigError) as e:
        make()
    assert str(e.value) == message and "\n" not in str(e.value)
