"""The training options' one source: names, defaults, help texts and checks, without ML imports.

:mod:`votabench_d2po.config` builds the trainer configs from these fields (they subclass transformers'
``TrainingArguments``); the ``votabench train`` options read their help from ``metadata["help"]`` here, so
the command starts without loading torch. The paper's presets are data here too.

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

from votabench import spec
from votabench.errors import VotabenchError


class ConfigError(VotabenchError, ValueError):
    """An option out of range or inconsistent with another; the message names it."""


# What SFT learns to answer: SFT rows' last message, or preference rows' chosen answer (the "same prompts"
# control: SFT on exactly the prompts and chosen answers a preference stage trains on).
SFT_TARGETS = ("messages", "chosen")


def opt(default: Any, help: str, **kw: Any) -> Any:
    """A dataclass field whose ``help`` is shared by the CLI, the docs and ``HfArgumentParser``."""
    return field(default=default, metadata={"help": help, **kw})


def help_of(name: str) -> str:
    """The help text of option ``name`` (the one source the CLI reads)."""
    for cls in (DPOOptions, LoraOptions):  # DPOOptions holds TrainOptions' fields too
        try:
            return spec.help_of(cls, name)
        except KeyError:
            continue
    raise KeyError(name)


@dataclass
class LoraOptions:
    r: int = opt(16, "LoRA rank.")
    alpha: int = opt(32, "LoRA alpha.")
    dropout: float = opt(0.05, "LoRA dropout.")
    target_modules: tuple[str, ...] | str = opt("all-linear", "Modules given LoRA adapters.")

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if self.r < 1:
            raise ConfigError(f"lora r must be >= 1, got {self.r}")
        if not 0 <= self.dropout < 1:
            raise ConfigError(f"lora dropout must be in [0, 1), got {self.dropout}")


@dataclass
class TrainOptions:
    """Options shared by SFT and preference training (votabench's names; see ``config`` for the mapping
    onto ``TrainingArguments``)."""

    learning_rate: float = opt(3e-5, "Learning rate.")
    epochs: float = opt(3.0, "Epochs over the data.")
    batch_size: int = opt(32, "Examples per optimizer step, all ranks.")
    micro_batch_size: int = opt(4, "Examples per forward on each rank.")
    grad_accum: int | None = opt(None, "Accumulation steps (default: derived).")
    max_length: int = opt(4096, "Max tokens of prompt + answer.")
    truncation: str = opt("skip", "'skip' (default) or 'prompt_left'.")
    min_prompt_tokens: int = opt(16, "Fewest prompt tokens prompt_left truncation may leave.")
    max_steps: int = opt(-1, "Stop after N optimizer steps (overrides epochs).")
    warmup_ratio: float = opt(0.03, "Share of the steps with a linear learning-rate warmup.")
    lr_scheduler: str = opt("cosine", "Learning-rate schedule (a transformers scheduler name).")
    weight_decay: float = opt(0.0, "AdamW weight decay.")
    max_grad_norm: float = opt(1.0, "Gradient clipping norm.")
    bf16: bool = opt(False, "bf16 autocast.")
    model_dtype: str = opt("float32", "Weights as loaded: float32 (master weights), bfloat16, float64.")
    gradient_checkpointing: bool = opt(False, "Recompute activations in backward.")
    lora: LoraOptions | None = field(
        default=None, metadata={"help": "Train LoRA adapters (merged into the final model)."}
    )
    seed: int = opt(0, "Seed of init, sampling order and dropout.")
    logging_steps: int = opt(1, "Log every N steps.")
    save_steps: int | None = opt(
        None, "Checkpoint every N steps (default: about 10 per run, at least every 500)."
    )
    save_total_limit: int | None = opt(2, "Checkpoints kept (the newest).")
    strict_data: bool = opt(False, "Stop at the first bad row instead of skipping it.")
    sft_target: str = opt(
        "messages",
        "What sft trains on: 'messages' (SFT rows, their last message) or 'chosen' (preference rows: the "
        "chosen answer after the pair's prompt).",
    )
    num_workers: int = opt(0, "Data loader worker processes.")
    report_to: str = opt("none", "'none', 'tensorboard', 'wandb', ...")
    show_progress: bool = opt(True, "Show a progress bar.")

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
        if self.sft_target not in SFT_TARGETS:
            raise ConfigError(f"sft_target must be 'messages' or 'chosen', not {self.sft_target!r}")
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


@dataclass
class DPOOptions(TrainOptions):
    """DPO and D²PO. ``kinds=("action",)`` is the paper's DPO baseline; both kinds with ``lam`` is D²PO.

    ``loss_mode``:

    * ``"balanced"`` (default): every micro-batch on every rank holds ``micro_batch_size - state_per_batch``
      action pairs and ``state_per_batch`` state pairs, and the loss is the action-pair mean plus ``lam``
      times the state-pair mean: L = L_action + λ·L_state exactly as the paper writes it.
    * ``"mixed"``: one shuffled dataset of both kinds; the loss is the mean over the pairs of the batch
      with state pairs weighted by ``lam`` (each kind's share of a batch then varies from batch to batch).

    ``state_length_norm``: the state term compares log-probs per answer token (each state answer's sum
    divided by its own token count, policy and reference alike) instead of the paper's summed ones, so a
    long state description does not weigh more than a short one; the action term is unchanged.
    """

    learning_rate: float = opt(5e-7, "Learning rate.")
    epochs: float = opt(1.0, "Epochs over the data.")
    beta: float = opt(0.1, "DPO β (preference methods).")
    lam: float = opt(1.0, "λ: weight of the state term (d2po).")
    kinds: tuple[str, ...] = opt(("action", "state"), "Pair kinds trained on: action, state or both.")
    loss_mode: str = opt("balanced", "'balanced' (default) or 'mixed' (d2po).")
    state_per_batch: int | None = opt(
        None, "State pairs per micro-batch (d2po; default: in proportion to the two kinds' sizes)."
    )
    state_length_norm: bool = opt(
        False, "State pairs' log-probs averaged per answer token instead of summed (d2po)."
    )
    reference: str = opt("live", "'live' (default) or 'precomputed' reference log-probs.")
    ref_cache_dir: str | None = opt(
        None, "Where precomputed reference log-probs are cached (default OUT/ref_logps)."
    )
    ref_batch_size: int | None = opt(
        None, "Micro-batch size of the precompute pass (default micro_batch_size)."
    )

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
        if self.state_length_norm and "state" not in self.kinds:
            raise ConfigError("state_length_norm normalises the state term; it needs state pairs (d2po)")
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


def option_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


@dataclass(frozen=True)
class TrainRun:
    """The training stage's spec as its run file records it (``votabench_train.json``, a
    :class:`votabench_d2po.rundir.TrainManifest`): what makes two trainings the same run. ``options`` are
    votabench's options as given (not the whole ``TrainingArguments``); a resume compares them but for
    those that do not change what is computed (:data:`votabench_d2po.rundir.FREE_OPTIONS`)."""

    method: str  # sft, dpo or d2po
    base_model: str  # resolved path of the base checkpoint
    data: str  # resolved path of the data directory or file
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Preset:
    name: str
    kind: str  # "sft" | "dpo": the config class
    overrides: dict[str, Any] = field(default_factory=dict)
    doc: str = ""

    def defaults(self) -> dict[str, Any]:
        """Every option's value in this preset (no ML import)."""
        cls = TrainOptions if self.kind == "sft" else DPOOptions
        return {**{f.name: f.default for f in dataclasses.fields(cls)}, **self.overrides}


# The paper (§4.1, Implementation Details): full-parameter tuning; SFT 3 epochs, lr 3e-5, batch 32;
# then D²PO 1 epoch, lr 5e-7, batch 32, λ = 1; "the DPO implementation is kept identical". β is not
# stated there; 0.1 is the common DPO default.
PRESETS: dict[str, Preset] = {
    "sft": Preset("sft", "sft", dict(learning_rate=3e-5, epochs=3, batch_size=32), "paper SFT stage"),
    "dpo": Preset(
        "dpo",
        "dpo",
        dict(learning_rate=5e-7, epochs=1, batch_size=32, kinds=("action",), lam=0.0),
        "paper DPO baseline: action pairs only",
    ),
    "d2po": Preset(
        "d2po",
        "dpo",
        dict(learning_rate=5e-7, epochs=1, batch_size=32, kinds=("action", "state"), lam=1.0),
        "paper D²PO: action + λ·state, λ = 1",
    ),
}
