"""Thin ``transformers.Trainer`` subclasses: SFT, and DPO / D²PO with this project's own loss.

``Trainer`` keeps what it does well (optimizer, schedule, accumulation, accelerate / DeepSpeed / FSDP,
checkpoints, resume); the subclasses add the loss, the reference, the kind-balanced sampler, per-kind
metrics and the checkpoint metadata (``votabench.json``).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
from collections import defaultdict
from pathlib import Path
from typing import Any

import torch
import transformers
from torch.utils.data import DataLoader
from transformers import TrainerControl, TrainerState, TrainingArguments

from votabench_d2po.config import MAX_SAVE_INTERVAL, DPOConfig, TrainConfig
from votabench_d2po.loss import forward_logps, preference_loss
from votabench_d2po.reference import adapter_disabled
from votabench_d2po.sampler import KindBalancedBatchSampler

KIND_NAMES = ("action", "state")


class _Base(transformers.Trainer):
    """Shared parts: list-of-Example datasets, per-kind metric sums, checkpoint metadata. The processor
    (``processing_class``) is saved by ``Trainer`` itself into every checkpoint and the final model."""

    def __init__(self, *args: Any, config: TrainConfig, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.config = config
        self.loss_is_scaled_for_ga = False  # our loss is a per-micro-batch mean; Trainer divides by GA
        self.checkpoint_meta: dict[str, Any] = {}  # written as votabench.json into every checkpoint
        self._sums: dict[str, float] = defaultdict(float)
        self._counts: dict[str, float] = defaultdict(float)

    def _add(self, name: str, values: torch.Tensor, kinds: torch.Tensor) -> None:
        self._sums[name] += float(values.sum())
        self._counts[name] += values.numel()
        for k, kname in enumerate(KIND_NAMES):
            sel = values[kinds == k]
            if sel.numel():
                self._sums[f"{name}/{kname}"] += float(sel.sum())
                self._counts[f"{name}/{kname}"] += sel.numel()

    def log(self, logs: dict[str, float], start_time: float | None = None) -> None:
        if self._counts and "loss" in logs:  # training logs only
            for k, n in self._counts.items():
                logs[k] = self._sums[k] / n
            self._sums.clear()
            self._counts.clear()
        super().log(logs, start_time)

    def _save_checkpoint(self, model: Any, trial: Any) -> None:
        """Write ``checkpoint-N`` in a staging folder and rename it into place once complete, so a kill
        mid-save never leaves a partial checkpoint where ``--resume`` looks; then rotate old ones."""
        from transformers.trainer_utils import rotate_checkpoints

        from votabench_d2po.meta import CHECKPOINT_FILE
        from votabench_d2po.rundir import STAGING_DIR

        run_dir = Path(self._get_output_dir(trial))
        staging = run_dir / STAGING_DIR
        name = f"checkpoint-{self.state.global_step}"
        main = self.args.should_save and is_rank0()
        if main:
            shutil.rmtree(staging / name, ignore_errors=True)  # a save of this step cut short by a kill
        self._barrier()  # before any rank writes its part (RNG states, shards)
        limit = self.args.save_total_limit
        self.args.output_dir, self.args.save_total_limit = str(staging), None
        try:
            super()._save_checkpoint(model, trial)
        finally:
            self.args.output_dir, self.args.save_total_limit = str(run_dir), limit
        self._barrier()  # every rank's part is in the staging folder
        if main:
            meta = {**self.checkpoint_meta, "global_step": self.state.global_step}
            (staging / name / CHECKPOINT_FILE).write_text(json.dumps(meta, indent=2, default=str) + "\n")
            final = run_dir / name
            if final.exists():  # an older save of the same step (a resumed run passing it again)
                shutil.rmtree(final)
            os.replace(staging / name, final)
            with contextlib.suppress(OSError):
                staging.rmdir()  # only when empty
            rotate_checkpoints(
                output_dir=str(run_dir),
                save_total_limit=limit,
                best_model_checkpoint=self.state.best_model_checkpoint,
                use_mtime=True,
            )
        self._barrier()

    def _barrier(self) -> None:
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            torch.distributed.barrier()  # also where accelerate runs each rank as a single process (CPU)
        else:
            self.accelerator.wait_for_everyone()


def is_rank0() -> bool:
    """The process that writes run files: rank 0 of torch.distributed (or of the launcher's ``RANK``)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank() == 0
    return int(os.environ.get("RANK", "0")) == 0


class SFTTrainer(_Base):
    """Cross-entropy on the answer tokens (mean over the micro-batch's answer tokens)."""

    def compute_loss(
        self,
        model: torch.nn.Module,
        inputs: dict[str, Any],
        return_outputs: bool = False,
        num_items_in_batch: torch.Tensor | int | None = None,
    ) -> torch.Tensor | tuple[torch.Tensor, Any]:
        logps, n_tokens = forward_logps(model, inputs)
        loss = -logps.sum() / n_tokens.sum().clamp(min=1)
        if model.training:
            stats = torch.stack([-logps.detach() / n_tokens.clamp(min=1), n_tokens.float()])
            kinds = inputs["kind"]
            stats, kinds = self.accelerator.gather(stats.T.contiguous()).T, self.accelerator.gather(kinds)
            self._add("nll_per_token", stats[0], kinds)
            self._add("answer_tokens", stats[1], kinds)
        return (loss, None) if return_outputs else loss


class PreferenceTrainer(_Base):
    """Sigmoid DPO over concatenated chosen+rejected, weighted into L_action + λ·L_state.

    Reference, in order of preference: ``ref_table`` (precomputed [N, 2] log-probs, indexed by the
    batch's dataset indices), ``ref_model`` (a frozen copy, already placed by
    :func:`~votabench_d2po.reference.prepare_reference`), else the policy with its PEFT adapters disabled.
    """

    config: DPOConfig

    def __init__(
        self,
        *args: Any,
        config: DPOConfig,
        ref_model: Any = None,
        ref_table: torch.Tensor | None = None,
        **kwargs: Any,
    ):
        super().__init__(*args, config=config, **kwargs)
        self.ref_model = ref_model
        self.ref_table = ref_table.to(self.args.device) if ref_table is not None else None
        if self.ref_model is None and self.ref_table is None and not _is_peft(self.model):
            raise ValueError(
                "a reference is needed: ref_model, ref_table, or a PEFT model (adapter-disabled base)"
            )

    # -- data: fixed action/state composition per micro-batch (balanced mode)
    def get_train_dataloader(self) -> DataLoader[Any]:
        cfg = self.config
        if cfg.loss_mode != "balanced":
            return super().get_train_dataloader()
        examples = self.train_dataset
        if not isinstance(examples, list):
            raise TypeError("the balanced sampler needs the list of Examples that build_trainer gives")
        sampler = KindBalancedBatchSampler(
            [e.kind for e in examples],
            cfg.micro_batch_size,
            cfg.state_per_batch,
            seed=self.args.seed,
        )
        self.batch_sampler = sampler
        loader: DataLoader[Any] = DataLoader(
            examples,  # type: ignore[arg-type]  # torch annotates Dataset only; a list is a map-style dataset
            batch_sampler=sampler,
            collate_fn=self.data_collator,
            num_workers=self.args.dataloader_num_workers,
            pin_memory=self.args.dataloader_pin_memory,
        )
        prepared: DataLoader[Any] = self.accelerator.prepare(loader)
        return prepared

    def reference_logps(self, model: Any, inputs: dict[str, Any]) -> torch.Tensor:
        if self.ref_table is not None:
            ref = self.ref_table[inputs["index"]]
            return torch.cat([ref[:, 0], ref[:, 1]])
        with torch.no_grad():
            if self.ref_model is not None:
                return forward_logps(self.ref_model, inputs)[0]
            with adapter_disabled(model):
                return forward_logps(model, inputs)[0]

    def compute_loss(
        self,
        model: torch.nn.Module,
        inputs: dict[str, Any],
        return_outputs: bool = False,
        num_items_in_batch: torch.Tensor | int | None = None,
    ) -> torch.Tensor | tuple[torch.Tensor, Any]:
        cfg = self.config
        logps, n_tokens = forward_logps(model, inputs)
        ref = self.reference_logps(model, inputs).to(logps.dtype)
        kinds = inputs["kind"]
        loss, stats = preference_loss(
            logps, ref, n_tokens, kinds, beta=cfg.beta, lam=cfg.lam, mode=cfg.loss_mode,
            state_length_norm=cfg.state_length_norm,
        )  # fmt: skip
        if model.training:
            names = [k for k in stats if k != "losses"]
            table = torch.stack([stats["losses"], *(stats[k] for k in names)], dim=1).float()
            table, kinds = self.accelerator.gather(table), self.accelerator.gather(kinds)
            self._add("pair_loss", table[:, 0], kinds)
            for j, name in enumerate(names, 1):
                self._add(name, table[:, j], kinds)
        return (loss, None) if return_outputs else loss


def _is_peft(model: Any) -> bool:
    try:
        from peft import PeftModel
    except ImportError:
        return False
    return isinstance(model, PeftModel)


class RichProgress(transformers.TrainerCallback):
    """A rich progress bar with the latest loss / accuracy / margin, on the main process only."""

    def __init__(self) -> None:
        self.progress: Any = None
        self.task: Any = None

    def on_train_begin(
        self, args: TrainingArguments, state: TrainerState, control: TrainerControl, **kwargs: Any
    ) -> None:
        if not state.is_world_process_zero:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn("[bold]train"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"),
        )
        self.progress.start()
        self.task = self.progress.add_task(
            "train", total=state.max_steps, completed=state.global_step, info=""
        )

    def on_step_end(
        self, args: TrainingArguments, state: TrainerState, control: TrainerControl, **kwargs: Any
    ) -> None:
        if self.progress is not None:
            self.progress.update(self.task, completed=state.global_step)

    def on_log(
        self,
        args: TrainingArguments,
        state: TrainerState,
        control: TrainerControl,
        logs: dict[str, float] | None = None,
        **kwargs: Any,
    ) -> None:
        if self.progress is None or not logs:
            return
        keys = ("loss", "rewards/accuracies", "rewards/margins", "nll_per_token")
        info = "  ".join(f"{k.split('/')[-1]}={logs[k]:.4g}" for k in keys if k in logs)
        self.progress.update(self.task, info=info)

    def on_train_end(
        self, args: TrainingArguments, state: TrainerState, control: TrainerControl, **kwargs: Any
    ) -> None:
        if self.progress is not None:
            self.progress.stop()
            self.progress = None


DEFAULT_SAVES = 10  # checkpoints over a run when --save-steps is not given, but at least every
# MAX_SAVE_INTERVAL steps


def default_save_steps(max_steps: int) -> int:
    return max(1, min(MAX_SAVE_INTERVAL, math.ceil(max_steps / DEFAULT_SAVES)))


class AutoSaveSteps(transformers.TrainerCallback):
    """Sets the save interval from the run's length, once it is known (:func:`default_save_steps`)."""

    def on_train_begin(
        self, args: TrainingArguments, state: TrainerState, control: TrainerControl, **kwargs: Any
    ) -> None:
        state.save_steps = default_save_steps(state.max_steps)


class StopOnSignal(transformers.TrainerCallback):
    """After ``request()`` (the SIGINT/SIGTERM handler calls it), the current optimizer step ends, a
    checkpoint is saved and training stops. Under several processes the request is shared, so every rank
    stops at the same step."""

    def __init__(self) -> None:
        self.requested = False
        self.stopped_at: int | None = None

    def request(self) -> None:
        self.requested = True

    def on_step_end(
        self, args: TrainingArguments, state: TrainerState, control: TrainerControl, **kwargs: Any
    ) -> TrainerControl:
        stop = self.requested
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            flag = torch.tensor([int(stop)], device=args.device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            stop = bool(flag.item())
        if stop and state.global_step < state.max_steps:
            control.should_save = True
            control.should_training_stop = True
            self.stopped_at = state.global_step
        return control


class JsonlLog(transformers.TrainerCallback):
    """Appends every log line (step, epoch, metrics) to ``metrics.jsonl`` on the main process."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def on_log(
        self,
        args: TrainingArguments,
        state: TrainerState,
        control: TrainerControl,
        logs: dict[str, float] | None = None,
        **kwargs: Any,
    ) -> None:
        if state.is_world_process_zero and logs:
            with open(self.path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps({"step": state.global_step, "epoch": state.epoch, **logs}) + "\n")
