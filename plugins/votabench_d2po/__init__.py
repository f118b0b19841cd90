"""D²PO trainer plugin: SFT, DPO and D²PO (action + λ·state preference pairs) on transformers + accelerate.

Light to import: torch and transformers load only when training starts. Data format and writer:
:mod:`votabench.runs.training_data`; options and the paper's presets: :mod:`votabench_d2po.options` (light)
  and
:mod:`votabench_d2po.config` (the ``TrainingArguments`` subclasses); training
from paths: :func:`votabench_d2po.api.train`; CLI: ``votabench train sft|dpo|d2po``.
"""

from __future__ import annotations

from importlib.resources import files

__all__ = ["accelerate_config"]

ACCELERATE_CONFIGS = ("ddp", "zero2", "zero3", "fsdp")


def accelerate_config(name: str) -> str:
    """Path of a shipped accelerate config: ``ddp``, ``zero2``, ``zero3`` or ``fsdp``."""
    if name not in ACCELERATE_CONFIGS:
        raise ValueError(f"unknown accelerate config {name!r}; available: {', '.join(ACCELERATE_CONFIGS)}")
    return str(files(__name__) / "configs" / f"{name}.yaml")
