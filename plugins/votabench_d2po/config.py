"""The trainer configs: transformers' ``TrainingArguments`` with votabench's options, and the presets.

As TRL's ``DPOConfig`` does, :class:`SFTConfig` and :class:`DPOConfig` are ``TrainingArguments``
dataclasses, so the object that holds β and λ is the one the ``Trainer`` runs with. The options' names,
defaults, help texts and checks are declared once in :mod:`votabench_d2po.options` (importable without
torch, for the CLI's help); here ``__post_init__`` checks them (one-line :class:`ConfigError`) and maps
them onto the ``TrainingArguments`` fields they set (``epochs`` → ``num_train_epochs``,
``micro_batch_size`` → ``per_device_train_batch_size``, ``lr_scheduler`` → ``lr_scheduler_type``, ...).
Fields of ``TrainingArguments`` itself that no option sets keep transformers' meaning.

A run records :meth:`TrainConfig.options` (votabench's fields only, as given) in its run file and
checkpoints; that, not the whole ``TrainingArguments``, is what ``--resume`` compares.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch
from transformers import TrainingArguments

from votabench_d2po.options import (
    PRESETS,
    ConfigError,
    DPOOptions,
    LoraOptions,
    Preset,
    TrainOptions,
    help_of,
    option_names,
)

__all__ = [
    "PRESETS", "ConfigError", "DPOConfig", "LoraOptions", "Preset", "SFTConfig", "TrainConfig", "help_of",
    "preset",
]  # fmt: skip

MAX_SAVE_INTERVAL = 500  # the save interval set before a run's length is known (see trainers.AutoSaveSteps)
# transformers 5 renamed gradient_checkpointing to activation_checkpointing (the old name warns).
_CKPT = (
    "activation_checkpointing"
    if any(f.name == "activation_checkpointing" for f in dataclasses.fields(TrainingArguments))
    else "gradient_checkpointing"
)


# misc: TrainOptions narrows gradient_checkpointing, logging_steps, report_to and save_steps to the
# values votabench accepts; mypy wants a field's type identical in both bases.
@dataclass
class TrainConfig(TrainOptions, TrainingArguments):  # type: ignore[misc]
    """Options shared by SFT and preference training, as ``TrainingArguments``."""

    def __post_init__(self) -> None:
        self.validate()
        # what the user gave, before TrainingArguments normalises shared fields (report_to "none" -> [])
        self._options = {name: getattr(self, name) for name in self._option_names()}
        self.num_train_epochs = self.epochs
        self.per_device_train_batch_size = self.micro_batch_size
        self.lr_scheduler_type = self.lr_scheduler
        self.warmup_steps = self.warmup_ratio  # a float < 1 is a ratio of the run's steps
        self.data_seed = self.seed
        self.dataloader_num_workers = self.num_workers
        self.dataloader_pin_memory = torch.cuda.is_available()
        self.remove_unused_columns = False  # the collators read the Example fields
        self.disable_tqdm = True  # the rich bar replaces it
        setattr(self, _CKPT, self.gradient_checkpointing)
        if self.gradient_checkpointing:
            setattr(self, f"{_CKPT}_kwargs", {"use_reentrant": False})
        if self.bf16 and not torch.cuda.is_available():
            self.use_cpu = True  # bf16 autocast on CPU; transformers refuses bf16 without a GPU otherwise
        auto_save = self.save_steps is None  # None: set per run by AutoSaveSteps
        if auto_save:
            self.save_steps = MAX_SAVE_INTERVAL
        super().__post_init__()  # type: ignore[no-untyped-call]  # unannotated in transformers
        if auto_save:
            self.save_steps = None

    @classmethod
    def _option_names(cls) -> tuple[str, ...]:
        return option_names(DPOOptions if issubclass(cls, DPOOptions) else TrainOptions)

    def options(self) -> dict[str, Any]:
        """votabench's options as given (what a run records and ``--resume`` compares)."""
        return dict(self._options)

    def replace(self, **changes: Any) -> Any:
        """A copy with some options changed, checked again."""
        unknown = set(changes) - set(self._option_names())
        if unknown:
            raise ConfigError(f"unknown option(s) {', '.join(sorted(unknown))}; see votabench train --help")
        return type(self)(**{**self._options, **changes})

    def training_args(self, out: str, accum: int, vision: bool) -> TrainConfig:
        """The arguments one run's Trainer gets: this config with the run's output and world size."""
        return dataclasses.replace(
            self,
            output_dir=str(out),
            gradient_accumulation_steps=accum,
            save_steps=self.save_steps or MAX_SAVE_INTERVAL,
            # A VLM's vision tower is idle on text-only batches; DDP must not wait for its gradients.
            ddp_find_unused_parameters=vision,
        )


@dataclass
class SFTConfig(TrainConfig):
    """Supervised fine-tuning: cross-entropy on the assistant answer tokens only."""


@dataclass
class DPOConfig(DPOOptions, TrainConfig):  # type: ignore[misc]  # the same four fields (see TrainConfig)
    __doc__ = DPOOptions.__doc__


def preset(name: str) -> TrainConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; available: {', '.join(PRESETS)}")
    p = PRESETS[name]
    return (SFTConfig if p.kind == "sft" else DPOConfig)(**p.overrides)
