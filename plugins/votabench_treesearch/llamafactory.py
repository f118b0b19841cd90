"""Convert a collection to LLaMA-Factory's dataset format (sharegpt; ``ranking: true`` for DPO).

Writes, next to our JSONL files (so image paths stay relative to the same directory)::

    DIR/dataset_info.json         the dataset registry LLaMA-Factory reads with --dataset_dir DIR
    DIR/lf_sft.json               votabench_sft          (SFT)
    DIR/lf_action_dpo.json        votabench_action_dpo   (DPO on action pairs)
    DIR/lf_state_dpo.json         votabench_state_dpo    (DPO on state pairs)

They are ``.json`` arrays, not ``.jsonl``, so our own trainer (which reads ``*.jsonl``) ignores them.
Each image part of a message becomes an ``<image>`` token, in order, matching the ``images`` list.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from votabench.io import atomic_write_text
from votabench.runs.training_data import PAIR_FILES, SFT_FILE

DATASETS = {
    "votabench_sft": ("lf_sft.json", SFT_FILE, False),
    "votabench_action_dpo": ("lf_action_dpo.json", PAIR_FILES["action"], True),
    "votabench_state_dpo": ("lf_state_dpo.json", PAIR_FILES["state"], True),
}
_ROLE = {"user": "human", "assistant": "gpt", "system": "system"}


def _text(content: Any) -> str:
    if isinstance(content, str):
        return content
    return "".join("<image>" if p.get("type") == "image" else p.get("text", "") for p in content)


def _turns(messages: list[dict[str, Any]]) -> tuple[str | None, list[dict[str, str]]]:
    system = None
    turns = []
    for m in messages:
        if m["role"] == "system":
            system = _text(m["content"])
        else:
            turns.append({"from": _ROLE[m["role"]], "value": _text(m["content"])})
    return system, turns


def convert_row(row: dict[str, Any], ranking: bool) -> dict[str, Any]:
    """One of our rows as a LLaMA-Factory sharegpt record."""
    if ranking:
        system, conv = _turns(row["prompt"])
        out: dict[str, Any] = {
            "conversations": conv,
            "chosen": _turns(row["chosen"])[1][-1],
            "rejected": _turns(row["rejected"])[1][-1],
        }
    else:
        system, conv = _turns(row["messages"])
        out = {"conversations": conv}
    if system:
        out["system"] = system
    if row.get("images"):
        out["images"] = list(row["images"])
    return out


def export(data_dir: str | Path) -> dict[str, int]:
    """Write the LLaMA-Factory files for ``data_dir``; return the number of records per dataset."""
    d = Path(data_dir)
    info: dict[str, Any] = {}
    counts: dict[str, int] = {}
    for name, (target, source, ranking) in DATASETS.items():
        src = d / source
        records = []
        if src.exists():
            with open(src, encoding="utf-8") as fh:
                records = [convert_row(json.loads(line), ranking) for line in fh if line.strip()]
        atomic_write_text(d / target, json.dumps(records, ensure_ascii=False) + "\n")
        columns = {"messages": "conversations"}
        if ranking:
            columns.update(chosen="chosen", rejected="rejected")
        if any("images" in r for r in records):
            columns["images"] = "images"
        if any("system" in r for r in records):
            columns["system"] = "system"
        info[name] = {"file_name": target, "formatting": "sharegpt", "ranking": ranking, "columns": columns}
        counts[name] = len(records)
    (d / "dataset_info.json").write_text(json.dumps(info, indent=2) + "\n")
    return counts
