"""A training run's output directory: what it holds, whether a command may write there, what resumes.

``OUT/votabench_train.json`` (a :class:`TrainManifest`, the training stage's manifest) is written when a
run starts (``status: running``) and again when it stops (``interrupted`` or ``finished``). It defines the
run (a :class:`~votabench_d2po.options.TrainRun`): method, base model, data and every option that changes
what is computed. So:

* a new run refuses an ``--out`` that holds a run (finished or not) unless ``overwrite``, which first
  removes that run's outputs (checkpoints, metrics, final model);
* ``--resume`` refuses options that differ from the recorded ones, naming them, with the check ``eval``
  and ``collect`` use (:func:`votabench.runs.records.check_resume`), and data whose content changed under
  the recorded path (``data_sha256``, :func:`votabench_d2po.data.data_digest`);
* ``--resume last`` takes the newest *complete* checkpoint. Checkpoints are written into a staging folder
  and renamed into place when complete (:meth:`votabench_d2po.trainers._Base._save_checkpoint`), and one
  without ``trainer_state.json`` is never taken;
* ``metrics.jsonl`` is cut back to the resumed checkpoint's step, so no step is logged twice.

No ML framework here.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import asdict, is_dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from votabench.io import atomic_write_text
from votabench.runs.records import Manifest, check_resume, git_commit, package_versions
from votabench.runs.rundir import RunDirError, manifest_from, read_manifest_file
from votabench.wording import opt
from votabench_d2po.data import data_digest
from votabench_d2po.options import ConfigError, DPOOptions, TrainOptions, TrainRun, option_names

if TYPE_CHECKING:
    from votabench_d2po.config import TrainConfig

RUN_FILE = "votabench_train.json"
METRICS_FILE = "metrics.jsonl"
STAGING_DIR = ".checkpoint-staging"
TRAINER_STATE = "trainer_state.json"
_CHECKPOINT = re.compile(r"^checkpoint-(\d+)$")
# Options that do not change what a run computes; a resumed run may set them differently.
# (A set here, not metadata on the option fields: HfArgumentParser passes every metadata entry to argparse.)
FREE_OPTIONS = frozenset(
    f"options.{name}"
    for name in ("show_progress", "logging_steps", "save_steps", "save_total_limit", "num_workers",
                 "report_to", "strict_data", "ref_cache_dir", "ref_batch_size", "gradient_checkpointing")
)  # fmt: skip
# Options added after runs were first recorded, with the value every run before them computed with: a run
# recorded without one resumes as if it had recorded that value.
ADDED_OPTIONS: dict[str, Any] = {"state_length_norm": False, "sft_target": "messages"}
_ML_PACKAGES = ("torch", "transformers", "accelerate", "peft")
# What a run writes into OUT (``--overwrite`` removes these, and nothing else).
_OUTPUT_FILES = (
    RUN_FILE, METRICS_FILE, "votabench.json", "config.json", "generation_config.json", "training_args.bin",
    "model.safetensors", "model.safetensors.index.json", "pytorch_model.bin", "adapter_config.json",
    "adapter_model.safetensors",
)  # fmt: skip
# The processor files the Trainer saves beside the weights (``processing_class``), so a checkpoint loads
# with AutoProcessor / AutoTokenizer by path.
PROCESSOR_FILES = (
    "tokenizer.json", "tokenizer_config.json", "special_tokens_map.json", "vocab.json", "merges.txt",
    "tokenizer.model", "added_tokens.json", "chat_template.jinja", "chat_template.json",
    "preprocessor_config.json", "processor_config.json", "video_preprocessor_config.json",
)  # fmt: skip


class Interrupted(ConfigError):
    """Training was stopped (SIGINT/SIGTERM) before it could save anything to resume from."""


class TrainManifest(Manifest[TrainRun]):
    """``votabench_train.json``: the run's :class:`TrainRun`, its status, and what it reported when it
    stopped (step, data report, ...; kept as they are)."""

    stage: Literal["train"] = "train"
    status: Literal["running", "interrupted", "finished"] | None = None


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def _instance(v: Any) -> bool:
    return is_dataclass(v) and not isinstance(v, type)


def _resolved(path: str | Path) -> str:
    return str(Path(path).expanduser().resolve())


def definition(method: str, model: str | Path, data: str | Path, cfg: TrainConfig) -> dict[str, Any]:
    """The run's manifest as JSON (what makes two runs the same run, compared on ``--resume``, and where
    it ran); the run file adds its status."""
    # votabench's options only (not the whole TrainingArguments); FREE_OPTIONS are recorded, not compared
    given = cfg.options().items()
    options = _jsonable({k: asdict(v) if _instance(v) else v for k, v in given})
    run = TrainRun(
        method=method, base_model=_resolved(model), data=_resolved(data), options=options,
        data_sha256=data_digest(data),
    )  # fmt: skip
    manifest = TrainManifest(config=run, packages=package_versions(_ML_PACKAGES), git_commit=git_commit())
    return manifest.model_dump(mode="json")


def read_run_file(out: Path) -> TrainManifest | None:
    """The run file through the one reader (an older layout migrated); None when there is none. An
    unreadable one raises :class:`votabench.runs.rundir.RunDirError` (a run was here, its definition is
    lost)."""
    return read_manifest_file(out / RUN_FILE, TrainManifest)


def write_run_file(out: Path, info: dict[str, Any]) -> None:
    """Write ``info`` (:func:`definition`'s manifest with the status and report) as the run file."""
    manifest = manifest_from(_jsonable(info), TrainManifest)
    atomic_write_text(out / RUN_FILE, manifest.model_dump_json(indent=2) + "\n")


def checkpoints(out: Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of every ``checkpoint-N`` folder, oldest step first (complete or not)."""
    if not out.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in out.iterdir() if (m := _CHECKPOINT.match(p.name)) and p.is_dir()]
    return sorted(found)


def is_complete(checkpoint: Path) -> bool:
    """A checkpoint the Trainer finished writing (its trainer state is the last file it writes)."""
    try:
        json.loads((checkpoint / TRAINER_STATE).read_text())
    except (OSError, ValueError):
        return False
    return True


def last_complete(out: Path) -> Path | None:
    done = [p for _, p in checkpoints(out) if is_complete(p)]
    return done[-1] if done else None


def checkpoint_step(checkpoint: Path) -> int:
    return int(json.loads((checkpoint / TRAINER_STATE).read_text()).get("global_step", 0))


def _recorded(data: Any) -> TrainManifest | None:
    """A run file's or a checkpoint's record of the run (paths as typed in older ones resolved); None when
    it is not one."""
    try:
        return _normalized(manifest_from(data, TrainManifest))
    except ValueError:
        return None


def _normalized(m: TrainManifest) -> TrainManifest:
    """``m`` with its paths resolved and the :data:`ADDED_OPTIONS` it does not record at the value runs
    before them computed with, so that a record and a new run are compared on the same options."""
    c = m.config
    names = option_names(TrainOptions if c.method == "sft" else DPOOptions)
    added = {k: v for k, v in ADDED_OPTIONS.items() if k in names}
    run = replace(
        c, base_model=_resolved(c.base_model), data=_resolved(c.data), options={**added, **c.options}
    )
    return m.model_copy(update={"config": run})


def prepare(
    out: Path, run: dict[str, Any], resume: bool | str | None, overwrite: bool, write: bool = True
) -> Path | None:
    """Check that this run may write ``out``; return the checkpoint to resume from (None: a fresh start).

    ``write=False`` (non-main ranks) only checks; the main rank also clears (``overwrite``), cuts
    ``metrics.jsonl`` back and removes incomplete checkpoints left by a kill.
    """
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{opt('--out', 'out')} {out} is a file; give a directory for the run")
    if resume and overwrite:
        raise ConfigError(
            f"{opt('--resume', 'resume')} continues the run in {opt('--out', 'out')} and "
            f"{opt('--overwrite', 'overwrite')} replaces it; give one of them"
        )
    try:
        info = read_run_file(out)
        lost = False
    except RunDirError:
        info, lost = None, True  # a run was here, its definition is lost
    found = checkpoints(out)
    has_run = info is not None or lost or bool(found) or (out / METRICS_FILE).exists()
    if not resume:
        if has_run and not overwrite:
            if info is not None and info.status in (None, "finished"):
                raise ConfigError(
                    f"{out} holds a finished {info.config.method} run; pass "
                    f"{opt('--overwrite', 'overwrite=True')} to replace it, or choose another "
                    f"{opt('--out', 'output folder')}"
                )
            if last_complete(out) is None:
                raise ConfigError(
                    f"{out} holds an unfinished training run with no complete checkpoint; pass "
                    f"{opt('--overwrite', 'overwrite=True')} to start over, or choose another "
                    f"{opt('--out', 'output folder')}"
                )
            raise ConfigError(
                f"{out} holds an unfinished training run; continue it with "
                f"{opt('--resume last', 'resume=True')}, or pass {opt('--overwrite', 'overwrite=True')} to "
                "start over"
            )
        if has_run and write:
            _clear(out)
        return None

    if resume is True:
        checkpoint = last_complete(out)
        if checkpoint is None:
            raise ConfigError(
                f"{opt('--resume', 'resume')}: no complete checkpoint-* folder in {out}; start without "
                f"{opt('--resume', 'resume')}"
            )
    else:
        checkpoint = Path(resume)
        if not checkpoint.is_dir():
            raise ConfigError(f"{opt('--resume', 'resume')} {resume}: no such checkpoint directory")
        if not is_complete(checkpoint):
            raise ConfigError(
                f"{opt('--resume', 'resume')} {resume}: not a complete checkpoint (it has no {TRAINER_STATE})"
            )
    recorded = _recorded(info.model_dump(mode="json")) if info is not None else None
    if recorded is None:  # the run file is gone: the checkpoint's own record, if it has one
        from votabench_d2po.meta import read_checkpoint_meta

        recorded = _recorded(read_checkpoint_meta(checkpoint).get("run"))
    if recorded is not None:
        new = _normalized(manifest_from(run, TrainManifest))
        check_resume(
            recorded, new, out, error=ConfigError, free=FREE_OPTIONS | {"data_sha256"},
            hint=f"resume with the recorded options, or pass {opt('--overwrite', 'overwrite=True')} to start "
            "over",
        )  # fmt: skip
        was, now = recorded.config.data_sha256, new.config.data_sha256
        if was is not None and was != now:  # the same path, other content: replaced or edited rows
            raise ConfigError(
                f"cannot resume {out}: the training data in {new.config.data} changed since the run "
                f"started (content sha256 {was[:12]}..., now {str(now)[:12]}...); put the recorded data "
                "back, or pass --overwrite to start over"
            )
    if write:
        step = checkpoint_step(checkpoint)
        trim_metrics(out / METRICS_FILE, step)
        for n, p in found:
            if n > step and not is_complete(p):
                shutil.rmtree(p, ignore_errors=True)  # a save cut short by a kill
        shutil.rmtree(out / STAGING_DIR, ignore_errors=True)
    return checkpoint


def trim_metrics(path: Path, step: int) -> None:
    """Keep the log lines up to ``step`` (training lines only at ``step`` itself): the resumed run logs
    the steps after it again, and its own end-of-run summary."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue  # a torn last line from a kill
        s = rec.get("step", 0) if isinstance(rec, dict) else None
        if isinstance(s, int) and (s < step or (s == step and "loss" in rec)):
            kept.append(line)
    atomic_write_text(path, "".join(f"{ln}\n" for ln in kept))


def _clear(out: Path) -> None:
    """Remove a previous run's outputs from ``out`` (never files this trainer does not write)."""
    for _, p in checkpoints(out):
        shutil.rmtree(p)
    shutil.rmtree(out / STAGING_DIR, ignore_errors=True)
    for name in (*_OUTPUT_FILES, *PROCESSOR_FILES):
        (out / name).unlink(missing_ok=True)
    for p in out.glob("model-*-of-*.safetensors"):
        p.unlink()
