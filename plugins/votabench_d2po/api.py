"""Train from paths: ``train("d2po", model=PATH, data=DIR, out=DIR, config=...)``; the CLI calls this.

These are the ``votabench.trainers`` entry points (``sft``, ``dpo``, ``d2po``): preference or SFT data
and a base checkpoint in, a checkpoint out that loads by path with ``AutoModel*`` (and so with the
``hf`` policy). Under LoRA the adapters are merged into the saved final model; intermediate
checkpoints hold the adapters (PEFT format) and the trainer state for resuming. Every checkpoint has a
``votabench.json`` with the recipe of its data (prompt mode, template, observation mode:
:mod:`votabench_d2po.meta`), which the ``hf`` policy uses by default. The output directory's rules
(refusing to overwrite a run, resume checks, complete checkpoints only): :mod:`votabench_d2po.rundir`.
SIGINT/SIGTERM stop after the current step with a checkpoint to resume from (before the first step, at
once: there is nothing to save yet).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from votabench.loop.workers import handling_stop_signals, soft_interrupts
from votabench.policies.recipe import Recipe
from votabench.wording import opt
from votabench_d2po.config import ConfigError, DPOConfig, LoraOptions, SFTConfig, TrainConfig, preset
from votabench_d2po.data import DataError, DataReport, data_files, load_rows

if TYPE_CHECKING:
    import torch

    from votabench_d2po.collators import PreferenceCollator
    from votabench_d2po.encoding import Example

METHODS = ("sft", "dpo", "d2po")


@dataclass
class TrainResult:
    out_dir: Path
    method: str
    metrics: dict[str, float]  # the last logged training metrics
    report: DataReport
    log_history: list[dict[str, Any]] = field(default_factory=list)
    ref_cache: Path | None = None
    interrupted: bool = False  # stopped by SIGINT/SIGTERM: ``checkpoint`` resumes it
    checkpoint: Path | None = None
    global_step: int = 0
    max_steps: int = 0


def _check_method(method: str, cfg: TrainConfig) -> None:
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; available: {', '.join(METHODS)}")
    if method == "sft" and not isinstance(cfg, SFTConfig):
        raise ConfigError("method 'sft' needs an SFTConfig")
    if method != "sft" and not isinstance(cfg, DPOConfig):
        raise ConfigError(f"method {method!r} needs a DPOConfig")
    if method != "sft" and cfg.sft_target != "messages":
        raise ConfigError(f"sft_target is an sft option; {method} trains on preference rows")
    if method == "dpo" and isinstance(cfg, DPOConfig) and tuple(cfg.kinds) != ("action",):
        raise ConfigError("method 'dpo' trains on action pairs only; use 'd2po' for state pairs")


def load_model(path: str | Path, family: str, dtype: str = "float32") -> Any:
    import torch
    from transformers import AutoModelForCausalLM, AutoModelForImageTextToText

    cls = AutoModelForCausalLM if family == "text" else AutoModelForImageTextToText
    # Default: float32 master weights, bf16 under autocast (bf16=True), as DeepSpeed keeps them too.
    return cls.from_pretrained(path, dtype=getattr(torch, dtype))


def _apply_lora(model: Any, lo: LoraOptions) -> Any:
    from peft import LoraConfig, get_peft_model

    target = lo.target_modules if isinstance(lo.target_modules, str) else list(lo.target_modules)
    return get_peft_model(
        model, LoraConfig(r=lo.r, lora_alpha=lo.alpha, lora_dropout=lo.dropout, target_modules=target)
    )


@dataclass
class Built:
    """A ready trainer and what went into it (``build_trainer``'s result)."""

    trainer: Any
    config: TrainConfig
    report: DataReport
    examples: list[Any]
    model_path: str
    ref_cache: Path | None
    recipe: Recipe | None = None  # how the checkpoints' prompts are made (the data's, or the base model's)


def build_trainer(
    method: str,
    model: str | Path,
    data: str | Path,
    out: str | Path,
    config: TrainConfig | None = None,
    callbacks: list[Any] | None = None,
    allow_download: bool = False,
) -> Built:
    """Load model, processor and data and assemble the trainer, without training (tests, notebooks).

    ``model``: a checkpoint directory, or a hub id in the local cache; any other id fails at once unless
    ``allow_download`` (or ``HF_HUB_OFFLINE=0``).
    """
    from accelerate import PartialState
    from transformers import AutoConfig
    from transformers.trainer_callback import PrinterCallback, ProgressCallback
    from votabench_hf.engine import resolve_model
    from votabench_hf.processing import load_processor

    from votabench_d2po.collators import PreferenceCollator, SFTCollator, VisionInputs, family_of
    from votabench_d2po.encoding import Encoder
    from votabench_d2po.meta import checkpoint_meta, data_recipe, resolve_recipe
    from votabench_d2po.rundir import definition
    from votabench_d2po.trainers import AutoSaveSteps, JsonlLog, PreferenceTrainer, RichProgress, SFTTrainer

    cfg = config if config is not None else preset(method)
    cfg.validate()
    _check_method(method, cfg)
    out = Path(out)
    state = PartialState()
    model_path = str(resolve_model(str(model), allow_download))

    family = family_of(AutoConfig.from_pretrained(model_path).model_type)
    vision = family != "text"
    processor = load_processor(model_path, vision=vision)
    tokenizer = processor.tokenizer
    pad_id = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id

    sft = method == "sft"
    kinds = tuple(cfg.kinds) if isinstance(cfg, DPOConfig) else ("action", "state")
    want = "sft" if sft and cfg.sft_target == "messages" else "pair"
    rows, report = load_rows(data, want, kinds, strict=cfg.strict_data)
    recipe = resolve_recipe(data_recipe(rows, data), data, model_path)  # refuses a contradiction early
    encoder = Encoder(processor, vision, cfg.max_length, cfg.truncation, cfg.min_prompt_tokens)
    examples = encoder.encode_all(rows, sft, report)
    if not examples:
        raise DataError(f"no rows left after tokenization; {report.summary()}")
    if state.is_main_process:
        out.mkdir(parents=True, exist_ok=True)

    accum = cfg.accumulation(state.num_processes)
    args = cfg.training_args(str(out), accum, vision)
    policy = load_model(model_path, family, cfg.model_dtype)
    vis = VisionInputs(family, processor)
    # processing_class: the Trainer saves the processor beside the weights, so checkpoints load by path
    common = dict(args=args, train_dataset=examples, config=cfg, processing_class=processor)

    ref_cache = None
    if sft:
        if cfg.lora:
            policy = _apply_lora(policy, cfg.lora)
        trainer: Any = SFTTrainer(model=policy, data_collator=SFTCollator(vis, pad_id), **common)
    else:
        assert isinstance(cfg, DPOConfig)  # _check_method
        collator = PreferenceCollator(vis, pad_id)
        ref_model = ref_table = None
        if cfg.reference == "precomputed":
            ref_table, ref_cache = _precomputed(policy, examples, collator, cfg, model_path, out, state)
        elif not cfg.lora:
            from votabench_d2po.reference import frozen_copy

            ref_model = frozen_copy(policy)
        if cfg.lora:
            policy = _apply_lora(policy, cfg.lora)
        trainer = PreferenceTrainer(
            model=policy, data_collator=collator, ref_model=ref_model, ref_table=ref_table, **common
        )
        if ref_model is not None:
            from votabench_d2po.reference import prepare_reference

            trainer.ref_model = prepare_reference(ref_model, trainer.accelerator)

    for cb in (ProgressCallback, PrinterCallback):
        trainer.remove_callback(cb)
    if cfg.show_progress:
        trainer.add_callback(RichProgress())
    trainer.add_callback(JsonlLog(out / "metrics.jsonl"))
    if cfg.save_steps is None:
        trainer.add_callback(AutoSaveSteps())
    for cb in callbacks or ():
        trainer.add_callback(cb)
    trainer.checkpoint_meta = {
        **checkpoint_meta(recipe, model_path, method),
        "run": definition(method, model_path, data, cfg),
    }
    return Built(trainer, cfg, report, examples, model_path, ref_cache, recipe)


def train(
    method: str,
    model: str | Path,
    data: str | Path,
    out: str | Path,
    config: TrainConfig | None = None,
    resume: bool | str | None = None,
    callbacks: list[Any] | None = None,
    *,
    overwrite: bool = False,
    allow_download: bool = False,
) -> TrainResult:
    """Run SFT / DPO / D²PO. ``config`` defaults to the paper's preset for ``method``.

    ``resume``: a checkpoint directory, or True for the newest complete ``checkpoint-*`` in ``out``; the
    run's method, model, data and options must be the recorded ones. Without it, an ``out`` that holds a
    run is refused unless ``overwrite``. SIGINT/SIGTERM (in the main thread) end the current step, save a
    checkpoint and return with ``interrupted=True``; a second signal stops at once. One that arrives while
    the model and the data load (before the first step) raises ``rundir.Interrupted`` at once.
    """
    from votabench_hf.engine import provenance, resolve_model

    from votabench_d2po import rundir

    out = Path(out)
    cfg = config if config is not None else preset(method)
    cfg.validate()
    _check_method(method, cfg)
    model_path = resolve_model(str(model), allow_download)  # fails at once, before torch even loads
    data_files(data)  # so does a data path that is missing or no regular file (a fifo would never end)

    from accelerate import PartialState
    from votabench_hf.quiet import quiet_transformers

    from votabench_d2po.meta import CHECKPOINT_FILE
    from votabench_d2po.trainers import StopOnSignal

    state = PartialState()
    main = state.is_main_process and int(os.environ.get("RANK", "0")) == 0  # one writer of run files
    run = rundir.definition(method, model_path, data, cfg)
    checkpoint = rundir.prepare(out, run, resume, overwrite, write=main)
    state.wait_for_everyone()

    stopper = StopOnSignal()
    note = "saving a checkpoint after this step (again: stop at once)"
    on_signal = soft_interrupts(stopper.request, lambda: stopper.requested, message=note)
    timings: dict[str, float] = {}  # this invocation's wall time per stage (a resumed run's own)
    with quiet_transformers(), on_signal:
        t0 = time.perf_counter()
        try:
            with stop_at_once():  # before the first step there is nothing to save: a signal ends it now
                built = build_trainer(method, model_path, data, out, cfg, [stopper, *(callbacks or ())])
        except KeyboardInterrupt:
            why = "interrupted before the first training step; nothing was saved"
            raise rundir.Interrupted(why) from None
        trainer, report, ref_cache = built.trainer, built.report, built.ref_cache
        record = {**run, "status": "running", "recipe": trainer.checkpoint_meta["recipe"]}
        # the base model's folder, chat-template hash and, for a GGUF file, its name and hash (as eval's)
        record["model_provenance"] = provenance(str(model), allow_download)
        if main:
            rundir.write_run_file(out, record)
        timings["setup_s"] = round(time.perf_counter() - t0, 3)  # model, data, reference log-probs
        t0 = time.perf_counter()
        trainer.train(resume_from_checkpoint=str(checkpoint) if checkpoint else None)
        timings["train_s"] = round(time.perf_counter() - t0, 3)
        t0 = time.perf_counter()
        history = trainer.state.log_history
        last: dict[str, float] = next((h for h in reversed(history) if "loss" in h), {})
        steps = (trainer.state.global_step, trainer.state.max_steps)
        if stopper.stopped_at is not None:
            if main:
                stopped = {**record, "status": "interrupted", "global_step": steps[0], "timings": timings}
                rundir.write_run_file(out, stopped)
            state.wait_for_everyone()
            saved = out / f"checkpoint-{stopper.stopped_at}"
            return TrainResult(out, method, last, report, history, ref_cache, True, saved, *steps)

        if cfg.lora:
            merged = trainer.accelerator.unwrap_model(trainer.model).merge_and_unload()
            if main:
                merged.save_pretrained(out)
                trainer.processing_class.save_pretrained(out)  # save_model would save the adapters only
        else:
            trainer.save_model(str(out))
    if main:
        meta = {**trainer.checkpoint_meta, "global_step": steps[0]}
        (out / CHECKPOINT_FILE).write_text(json.dumps(meta, indent=2, default=str) + "\n")
        timings["save_s"] = round(time.perf_counter() - t0, 3)  # the LoRA merge included
        rundir.write_run_file(out, {**_run_info(record, report, ref_cache, steps[0]), "timings": timings})
    state.wait_for_everyone()
    return TrainResult(out, method, last, report, history, ref_cache, False, None, *steps)


class SetupInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM before the first training step: nothing was saved. A KeyboardInterrupt, so that
    no library's ``except Exception`` swallows it on the way out."""


@contextlib.contextmanager
def stop_at_once() -> Iterator[None]:
    """While the block runs (in the main thread), SIGINT and SIGTERM raise :class:`SetupInterrupted` at
    once, even in a blocking call (importing torch, loading a model, reading a file), which a stop request
    would only end later. ``train`` runs its setup so; the CLI from before the run folder is locked."""

    def handler(signum: int, frame: Any) -> None:
        raise SetupInterrupted(signal.Signals(signum).name)

    with handling_stop_signals(handler):
        yield


def _precomputed(
    policy: Any,
    examples: list[Example],
    collator: PreferenceCollator,
    cfg: DPOConfig,
    model_path: str,
    out: Path,
    state: Any,
) -> tuple[torch.Tensor, Path]:
    from rich.progress import Progress

    from votabench_d2po.reference import (
        cache_path,
        compute_ref_logps,
        examples_hash,
        load_cache,
        model_hash,
        save_cache,
    )

    if not Path(model_path).is_dir():
        raise ConfigError(
            f"reference='precomputed' needs {opt('--model', 'model')} to be a local checkpoint directory"
        )
    m_hash, d_hash = model_hash(model_path), examples_hash(examples)
    path = cache_path(cfg.ref_cache_dir or out / "ref_logps", m_hash, d_hash)
    table = load_cache(path, m_hash, d_hash, len(examples))
    if table is None:
        policy.to(state.device)
        bs = cfg.ref_batch_size or cfg.micro_batch_size
        import torch

        # the same autocast as training's reference forward, so cached and live values agree
        autocast = torch.autocast(state.device.type, dtype=torch.bfloat16, enabled=cfg.bf16)
        with autocast, Progress(disable=not (state.is_main_process and cfg.show_progress)) as bar:
            task = bar.add_task("reference log-probs", total=len(examples))
            table = compute_ref_logps(
                policy,
                examples,
                collator,
                bs,
                state.device,
                state.process_index,
                state.num_processes,
                progress=lambda n: bar.advance(task, n),
            )
        if state.is_main_process:
            save_cache(path, table, m_hash, d_hash)
        state.wait_for_everyone()
    return table, path


def _run_info(
    record: dict[str, Any], report: DataReport, ref_cache: Path | None, step: int
) -> dict[str, Any]:
    import torch
    import transformers

    return {
        **record,
        "status": "finished",
        "global_step": step,
        "data_report": report.to_dict(),
        "ref_cache": str(ref_cache) if ref_cache else None,
        "world_size": int(os.environ.get("WORLD_SIZE", "1")),
        "versions": {"torch": torch.__version__, "transformers": transformers.__version__},
    }


def train_sft(model: str | Path, data: str | Path, out: str | Path, **options: Any) -> TrainResult:
    return train("sft", model, data, out, preset("sft").replace(**options))


def train_dpo(model: str | Path, data: str | Path, out: str | Path, **options: Any) -> TrainResult:
    return train("dpo", model, data, out, preset("dpo").replace(**options))


def train_d2po(model: str | Path, data: str | Path, out: str | Path, **options: Any) -> TrainResult:
    return train("d2po", model, data, out, preset("d2po").replace(**options))
