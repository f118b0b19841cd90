"""The reference policy: a frozen copy, the adapter-disabled base (PEFT), or log-probs cached on disk.

The cache holds log π_ref(chosen|prompt) and log π_ref(rejected|prompt) for every pair, keyed by a hash
of the reference model's files and a hash of the *tokenized* data (ids and image bytes), so a change of
tokenizer, chat template, truncation or data gives a new key, never a stale hit.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

from votabench_d2po.encoding import Example
from votabench_d2po.loss import forward_logps

CACHE_VERSION = 1


def model_hash(path: str | Path) -> str:
    """sha256 over the files of a checkpoint directory (names and contents)."""
    root = Path(path)
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(root)).encode())
        with open(f, "rb") as fh:
            while chunk := fh.read(1 << 24):
                h.update(chunk)
    return h.hexdigest()


def examples_hash(examples: list[Example]) -> str:
    h = hashlib.sha256()
    seen: dict[Path, str] = {}
    for e in examples:
        h.update(json.dumps([e.index, e.kind, e.prompt_ids, e.chosen_ids, e.rejected_ids]).encode())
        for p in e.images:
            if p not in seen:
                seen[p] = hashlib.sha256(p.read_bytes()).hexdigest()
            h.update(seen[p].encode())
    return h.hexdigest()


def cache_path(cache_dir: str | Path, m_hash: str, d_hash: str) -> Path:
    return Path(cache_dir) / f"ref-logps-{m_hash[:16]}-{d_hash[:16]}.pt"


@torch.no_grad()
def compute_ref_logps(
    model: Any,
    examples: list[Example],
    collator: Any,
    batch_size: int,
    device: torch.device,
    rank: int = 0,
    world_size: int = 1,
    progress: Any = None,
) -> torch.Tensor:
    """[N, 2] (chosen, rejected) reference log-probs; each rank scores its share, then all-reduce."""
    out = torch.zeros((len(examples), 2), dtype=torch.float64, device=device)
    mine = [e for e in examples if e.index % world_size == rank]
    was_training = model.training
    model.eval()
    for start in range(0, len(mine), batch_size):
        chunk = mine[start : start + batch_size]
        batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in collator(chunk).items()}
        logps, _ = forward_logps(model, batch)
        chosen, rejected = logps.double().chunk(2)
        idx = batch["index"]
        out[idx, 0], out[idx, 1] = chosen, rejected
        if progress is not None:
            progress(len(chunk))
    model.train(was_training)
    if world_size > 1:
        torch.distributed.all_reduce(out)  # disjoint shares: the sum is the whole table
    return out  # float64: the cache adds no round-off of its own


def save_cache(path: Path, table: torch.Tensor, m_hash: str, d_hash: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save({"version": CACHE_VERSION, "model": m_hash, "data": d_hash, "logps": table.cpu()}, tmp)
    tmp.replace(path)


def load_cache(path: Path, m_hash: str, d_hash: str, n: int) -> torch.Tensor | None:
    if not path.is_file():
        return None
    obj = torch.load(path, map_location="cpu", weights_only=True)
    ok = obj.get("version") == CACHE_VERSION and obj.get("model") == m_hash and obj.get("data") == d_hash
    if not ok or obj["logps"].shape != (n, 2):
        return None
    logps: torch.Tensor = obj["logps"]
    return logps


def frozen_copy(model: Any) -> Any:
    ref = copy.deepcopy(model)
    ref.eval()
    for p in ref.parameters():
        p.requires_grad_(False)
    return ref


def prepare_reference(ref: Any, accelerator: Any) -> Any:
    """Place the frozen reference for the run's distributed setup (no optimizer, no gradient sync).

    DDP / single device: moved to the device (no wrapper: it never needs gradient all-reduce).
    DeepSpeed: wrapped by ``deepspeed.initialize`` with the run's config, ZeRO-3 kept (the copy is sharded
    like the policy), lower stages turned into stage 0 (a plain replica). FSDP: sharded by accelerate.
    """
    from accelerate.utils import DistributedType

    dt = accelerator.distributed_type
    if dt == DistributedType.DEEPSPEED:
        import deepspeed

        cfg = copy.deepcopy(accelerator.state.deepspeed_plugin.deepspeed_config)
        stage = cfg.get("zero_optimization", {}).get("stage", 0)
        if stage != 3:
            cfg["zero_optimization"] = {"stage": 0}
        cfg.pop("optimizer", None)
        cfg.pop("scheduler", None)
        engine, *_ = deepspeed.initialize(model=ref, config=cfg)
        engine.eval()
        return engine
    if dt == DistributedType.FSDP:
        return accelerator.prepare_model(ref, evaluation_mode=True)
    return ref.to(accelerator.device)


@contextlib.contextmanager
def adapter_disabled(model: Any) -> Iterator[None]:
    """The base model of a PEFT model (adapters off) as the reference, without a second copy."""
    unwrapped = model.module if hasattr(model, "module") else model
    with unwrapped.disable_adapter():
        yield
