"""Training data derived from a collection, for round two's control arms (docs/method.md, round two).

* :func:`chosen_answers`: the "same prompts" SFT control, one SFT row (prompt + chosen answer) per action
  pair of a collection, so it trains on exactly the prompts and chosen answers DPO's pairs hold.
* :func:`shared_source`: the paper's shared-source variant, a seeded subsample of the pairs the SFT
  search itself wrote (action and state pairs in the collection's own proportion).

Each derived folder is written next to its source and renamed into place when complete, so a folder
that exists is whole. It holds the rows, a copy of the source's ``collect/manifest.json`` (the recipe the
trainer reads: the rows' prompts are the source's) and ``collect/derived.json`` saying what was taken
from where. Rows are written through :class:`votabench.runs.training_data.DataWriter`, which checks them.
"""

from __future__ import annotations

import json
import random
import shutil
from pathlib import Path
from typing import Any

DERIVED = Path("collect") / "derived.json"


def is_complete(folder: Path) -> bool:
    return (folder / DERIVED).is_file()


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of one JSONL file (none if it is absent)."""
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def count_rows(path: Path) -> int:
    if not path.is_file():
        return 0
    with open(path, encoding="utf-8") as fh:
        return sum(1 for line in fh if line.strip())


def _write(out: Path, source: Path, rows: list[dict[str, Any]], note: dict[str, Any]) -> dict[str, Any]:
    from votabench.runs.training_data import DataWriter

    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():  # left by an interrupted derivation
        shutil.rmtree(tmp)
    (tmp / "collect").mkdir(parents=True)
    if (source / "images").is_dir():  # rows name images relative to their folder (checked as written)
        (tmp / "images").symlink_to((source / "images").resolve(), target_is_directory=True)
    with DataWriter(tmp) as writer:
        for row in rows:
            writer.write(row)
    manifest = source / "collect" / "manifest.json"
    if manifest.is_file():
        shutil.copyfile(manifest, tmp / "collect" / "manifest.json")
    record = {"source": str(source), **note}
    (tmp / DERIVED).write_text(json.dumps(record, indent=2) + "\n")
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return record


def chosen_answers(source: Path, out: Path) -> dict[str, Any]:
    """SFT rows ``prompt + chosen`` of every action pair in ``source`` (one per pair, so a prompt with two
    rejected siblings is trained on twice, as DPO trains on its two pairs)."""
    from votabench.runs.training_data import PAIR_FILES, message_text, sft_row

    pairs = read_rows(source / PAIR_FILES["action"])
    if not pairs:
        raise ValueError(f"{source}: no action pairs to take chosen answers from")
    rows = [
        sft_row(
            p["episode_id"], p["step"], p["prompt"], message_text(p["chosen"]), images=p.get("images", ())
        )
        for p in pairs
    ]
    return _write(out, source, rows, {"rule": "prompt + chosen of each action pair", "n_sft": len(rows)})


def shared_source(source: Path, out: Path, n_pairs: int, seed: str) -> dict[str, Any]:
    """``n_pairs`` pairs drawn without replacement from ``source`` (seeded by ``seed``), action and state
    pairs in the source's proportion; all of them when it has no more. Rows keep the source's order."""
    from votabench.runs.training_data import PAIR_FILES

    if n_pairs < 1:
        raise ValueError(f"shared-source pairs must be >= 1, got {n_pairs}")
    action = read_rows(source / PAIR_FILES["action"])
    state = read_rows(source / PAIR_FILES["state"])
    total = len(action) + len(state)
    if not action:
        raise ValueError(f"{source}: no action pairs to subsample")
    n_action = min(len(action), round(n_pairs * len(action) / total))
    n_state = min(len(state), n_pairs - n_action)
    rng = random.Random(seed)
    keep_a = sorted(rng.sample(range(len(action)), n_action))
    keep_s = sorted(rng.sample(range(len(state)), n_state))
    rows = [action[i] for i in keep_a] + [state[i] for i in keep_s]
    note = {
        "rule": "seeded subsample of the pairs, kinds in proportion",
        "seed": seed,
        "n_pairs": n_pairs,
        "n_action_pairs": n_action,
        "n_state_pairs": n_state,
        "of": {"action": len(action), "state": len(state)},
    }
    return _write(out, source, rows, note)
