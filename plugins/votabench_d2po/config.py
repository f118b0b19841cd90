"""Training options as validated dataclasses, and presets with the paper's settings. No ML imports.

Batch sizes follow the paper's meaning: ``batch_size`` is the number of examples (SFT rows or preference
pairs) per optimizer step over all ranks; each rank runs ``micro_batch_size`` per forward and the
gradient is accumulated over ``batch_size / (micro_batch_size × world_size)`` forwards.

Truncation (``max_length``, counted in tokens of prompt + response, image tokens included):

* ``truncation="skip"`` (default): a row whose prompt + longest response is over ``max_length`` is skipped
  and counted as "too long" in the data report; nothing is ever cut silently.
* ``truncation="prompt_left"``: text-only rows keep the response whole and drop the *oldest* prompt tokens
  (the start of the history) to fit; rows with images, or whose response alone leaves fewer than
  ``min_prompt_tokens`` for the prompt, are still skipped and counted.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from votabench.errors import VotabenchError


class ConfigError(VotabenchError, ValueError):
    """An option out of range or inconsistent with another; the message names it."""


@dataclass
class LoraOptions:
    r: int = 16
    alpha: int = 32
    dropout: float = 0.05
    target_modules: tuple[str, ...] | str = "all-linear"

    def validate(self) -> None:
        if self.r < 1:
            raise ConfigError(f"lora r must be >= 1, got {self.r}")
        if not 0 <= self.dropout < 1:
            raise ConfigError(f"lora dropout must be in [0, 1), got {self.dropout}")


@dataclass
class TrainConfig:
    """Options shared by SFT and preference training."""

    learning_rate: float = 3e-5
    epochs: float = 3.0
    batch_size: int = 32
    micro_batch_size: int = 4
    grad_accum: int | None = None  # None: derived from batch_size, micro_batch_size and world size
    max_length: int = 4096
    truncation: str = "skip"  # "skip" | "prompt_left" (see module docstring)
    min_prompt_tokens: int = 16
    max_steps: int = -1  # > 0 overrides epochs
    warmup_ratio: float = 0.03
    lr_scheduler: str = "cosine"
    weight_decay: float = 0.0
    max_grad_norm: float = 1.0
    bf16: bool = False  # bf16 autocast over the weights of model_dtype
    model_dtype: str = "float32"  # weights as loaded: float32 (master weights), bfloat16, float64 (tests)
    gradient_checkpointing: bool = False
    lora: LoraOptions | None = None
    seed: int = 0
    logging_steps: int = 1
    save_steps: int | None = None  # None: about 10 checkpoints per run, at least every 500 steps
    save_total_limit: int | None = 2
    strict_data: bool = False  # a bad row raises instead of being skipped and counted
    num_workers: int = 0
    report_to: str = "none"  # or "tensorboard", "wandb", ... (transformers integrations)
    show_progress: bool = True

    def validate(self) -> None:
        if not self.learning_rate > 0:
            raise ConfigError(f"learning_rate must be > 0, got {self.learning_rate}")
        if not self.epochs > 0 and self.max_steps <= 0:
            raise ConfigError("give epochs > 0 or max_steps > 0")
        for name in ("batch_size", "micro_batch_size", "max_length", "logging_steps", "save_steps"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.grad_accum is not None and self.grad_accum < 1:
            raise ConfigError(f"grad_accum must be >= 1, got {self.grad_accum}")
        if self.truncation not in ("skip", "prompt_left"):
            raise ConfigError(f"truncation must be 'skip' or 'prompt_left', not {self.truncation!r}")
        if not 0 <= self.warmup_ratio < 1:
            raise ConfigError(f"warmup_ratio must be in [0, 1), got {self.warmup_ratio}")
        if self.model_dtype not in ("float32", "bfloat16", "float16", "float64"):
            raise ConfigError(
                f"model_dtype must be float32, bfloat16, float16 or float64, not {self.model_dtype!r}"
            )
        if self.lora is not None:
            self.lora.validate()

    def accumulation(self, world_size: int) -> int:
        """Forwards per optimizer step on each rank; checks that the batch divides evenly."""
        per_forward = self.micro_batch_size * world_size
        if self.grad_accum is not None:
            if self.grad_accum * per_forward != self.batch_size:
                raise ConfigError(
                    f"batch_size {self.batch_size} != micro_batch_size {self.micro_batch_size} × "
                    f"world size {world_size} × grad_accum {self.grad_accum}"
                )
            return self.grad_accum
        if self.batch_size % per_forward:
            raise ConfigError(
                f"batch_size {self.batch_size} is not a multiple of micro_batch_size "
                f"{self.micro_batch_size} × "
                f"world size {world_size}; change one of them or give grad_accum"
            )
        return self.batch_size // per_forward

    def replace(self, **changes: Any) -> Any:
        new = dataclasses.replace(self, **changes)
        new.validate()
        return new


@dataclass
class SFTConfig(TrainConfig):
    """Supervised fine-tuning: cross-entropy on the assistant answer tokens only."""


@dataclass
class DPOConfig(TrainConfig):
    """DPO and D²PO. ``kinds=("action",)`` is the paper's DPO baseline; both kinds with ``lam`` is D²PO.

    ``loss_mode``:

    * ``"balanced"`` (default): every micro-batch on every rank holds ``micro_batch_size - state_per_batch``
      action pairs and ``state_per_batch`` state pairs, and the loss is the action-pair mean plus ``lam``
      times the state-pair mean: L = L_action + λ·L_state exactly as the paper writes it.
    * ``"mixed"``: one shuffled dataset of both kinds; the loss is the mean over the pairs of the batch
      with state pairs weighted by ``lam`` (each kind's share of a batch then varies from batch to batch).
    """

    learning_rate: float = 5e-7
    epochs: float = 1.0
    beta: float = 0.1
    lam: float = 1.0
    kinds: tuple[str, ...] = ("action", "state")
    loss_mode: str = "balanced"
    state_per_batch: int | None = None  # None: in proportion to the two kinds' sizes (at least 1 each)
    reference: str = "live"  # "live" (frozen copy / adapter-disabled base) | "precomputed" (cached on disk)
    ref_cache_dir: str | None = None  # default: <out>/ref_logps
    ref_batch_size: int | None = None  # micro-batch size of the precompute pass (default micro_batch_size)

    def validate(self) -> None:
        super().validate()
        if not self.beta > 0:
            raise ConfigError(f"beta must be > 0, got {self.beta}")
        if self.lam < 0 or not math.isfinite(self.lam):
            raise ConfigError(f"lam (λ) must be a finite number >= 0, got {self.lam}")
        if not self.kinds or any(k not in ("action", "state") for k in self.kinds):
            raise ConfigError(f"kinds must be a non-empty subset of ('action', 'state'), got {self.kinds}")
        if self.loss_mode not in ("balanced", "mixed"):
            raise ConfigError(f"loss_mode must be 'balanced' or 'mixed', not {self.loss_mode!r}")
        if self.reference not in ("live", "precomputed"):
            raise ConfigError(f"reference must be 'live' or 'precomputed', not {self.reference!r}")
        if self.state_per_batch is not None:
            if set(self.kinds) != {"action", "state"}:
                raise ConfigError("state_per_batch needs both kinds")
            if not 1 <= self.state_per_batch < self.micro_batch_size:
                raise ConfigError(
                    f"state_per_batch must be in [1, micro_batch_size) = [1, {self.micro_batch_size}), "
                    f"got {self.state_per_batch}"
                )


@dataclass(frozen=True)
class Preset:
    name: str
    make: Any  # () -> TrainConfig
    doc: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


# The paper (§4.1, Implementation Details): full-parameter tuning; SFT 3 epochs, lr 3e-5, batch 32;
# then D²PO 1 epoch, lr 5e-7, batch 32, λ = 1; "the DPO implementation is kept identical". β is not
# stated there; 0.1 is the common DPO default.
PRESETS: dict[str, Preset] = {
    "sft": Preset("sft", lambda: SFTConfig(learning_rate=3e-5, epochs=3, batch_size=32), "paper SFT stage"),
    "dpo": Preset(
        "dpo",
        lambda: DPOConfig(learning_rate=5e-7, epochs=1, batch_size=32, kinds=("action",), lam=0.0),
        "paper DPO baseline: action pairs only",
    ),
    "d2po": Preset(
        "d2po",
        lambda: DPOConfig(learning_rate=5e-7, epochs=1, batch_size=32, kinds=("action", "state"), lam=1.0),
        "paper D²PO: action + λ·state, λ = 1",
    ),
}


def preset(name: str) -> TrainConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; available: {', '.join(PRESETS)}")
    cfg = PRESETS[name].make()
    cfg.validate()
    return cfg
