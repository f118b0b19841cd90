"""The training-data format: build, write and check rows. Import this to write data the trainer reads.

It lives in the core (not in the trainer plugin) so that the tree-search collector, the trainer and
user scripts share it without importing one another. No ML framework is imported here (only the
standard library and, lazily, PIL for images).

A data directory holds JSONL files and the images they name, by paths relative to the directory::

    DIR/sft.jsonl           SFT rows:  {"messages": [...], "images": [...], "kind", "episode_id", "step"}
    DIR/action_pairs.jsonl  pair rows: {"prompt": [...], "chosen": [...], "rejected": [...],
    DIR/state_pairs.jsonl               "images": [...], "kind": "action"|"state", "episode_id", "step"}
    DIR/images/*.png

The reader accepts any ``*.jsonl`` in the directory and tells rows apart by their fields, so other file
names work too. Preference rows are TRL's *conversational preference* format (so TRL, LLaMA-Factory
converters and any DPO code can read them) plus three fields of ours: ``kind``, ``episode_id``, ``step``.
Messages are ``{"role": ..., "content": [parts]}`` with parts ``{"type": "text", "text": ...}`` or
``{"type": "image"}``; the n-th image part of a row is the n-th path in ``images``.

Writing, as the collector does::

    from votabench.runs.training_data import DataWriter, action_pair, state_pair, sft_row, user_turn

    with DataWriter(out_dir) as w:
        img = w.save_image(pil_image, f"{episode_id}_{step}.png")        # -> "images/..._3.png"
        prompt = user_turn(prompt_text, n_images=1)                        # image part first, then text
        w.write(action_pair(episode_id, step, prompt, chosen_text, rejected_text, images=[img]))
        w.write(state_pair(episode_id, step, prompt2, chosen_state, rejected_state, images=[img]))
        w.write(sft_row(episode_id, step, prompt, chosen_text, images=[img]))

``DataWriter`` validates every row before writing it (a bad row raises ``RowError`` naming the
problem), appends and flushes one line per row, and can be reopened to append (resumable collection).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from votabench.errors import VotabenchError

KINDS = ("action", "state")
SFT_FILE = "sft.jsonl"
PAIR_FILES = {"action": "action_pairs.jsonl", "state": "state_pairs.jsonl"}
IMAGE_DIR = "images"
ROLES = ("system", "user", "assistant")


class RowError(VotabenchError, ValueError):
    """A training row that breaks the format; the message says which field and why."""


# ----------------------------------------------------------------------------------------- building rows
def text_part(text: str) -> dict[str, str]:
    return {"type": "text", "text": text}


def user_turn(text: str, n_images: int = 0, system: str | None = None) -> list[dict[str, Any]]:
    """A prompt of one user message: ``n_images`` image placeholders, then the text (optional system turn)."""
    turns: list[dict[str, Any]] = []
    if system:
        turns.append({"role": "system", "content": [text_part(system)]})
    content: list[dict[str, str]] = [{"type": "image"} for _ in range(n_images)]
    content.append(text_part(text))
    turns.append({"role": "user", "content": content})
    return turns


def assistant_turn(text: str) -> list[dict[str, Any]]:
    return [{"role": "assistant", "content": [text_part(text)]}]


def action_pair(
    episode_id: str,
    step: int,
    prompt: list[dict[str, Any]],
    chosen: str,
    rejected: str,
    images: Sequence[str] = (),
    **meta: Any,
) -> dict[str, Any]:
    """An action-selection pair: same prompt (goal, history, image), better vs worse reasoning+action."""
    return _pair("action", episode_id, step, prompt, chosen, rejected, images, meta)


def state_pair(
    episode_id: str,
    step: int,
    prompt: list[dict[str, Any]],
    chosen: str,
    rejected: str,
    images: Sequence[str] = (),
    **meta: Any,
) -> dict[str, Any]:
    """A state-prediction pair: prompt = current state + the chosen action; chosen = the true next state."""
    return _pair("state", episode_id, step, prompt, chosen, rejected, images, meta)


def _pair(
    kind: str,
    episode_id: str,
    step: int,
    prompt: list[dict[str, Any]],
    chosen: str,
    rejected: str,
    images: Sequence[str],
    meta: dict[str, Any],
) -> dict[str, Any]:
    row = {
        "kind": kind,
        "episode_id": str(episode_id),
        "step": int(step),
        "prompt": prompt,
        "chosen": assistant_turn(chosen),
        "rejected": assistant_turn(rejected),
        "images": list(images),
    }
    row.update(meta)  # extra fields (scores, judge, node ids) travel along; the trainer ignores them
    return row


def sft_row(
    episode_id: str,
    step: int,
    prompt: list[dict[str, Any]],
    response: str,
    images: Sequence[str] = (),
    kind: str = "action",
    **meta: Any,
) -> dict[str, Any]:
    row = {
        "kind": kind,
        "episode_id": str(episode_id),
        "step": int(step),
        "messages": [*prompt, *assistant_turn(response)],
        "images": list(images),
    }
    row.update(meta)
    return row


# ----------------------------------------------------------------------------------------- checking rows
def row_type(row: dict[str, Any]) -> str:
    """``"sft"`` or ``"pair"``, by the fields present; RowError if neither."""
    if "messages" in row:
        return "sft"
    if any(k in row for k in ("prompt", "chosen", "rejected")):
        return "pair"
    raise RowError("row has neither 'messages' (SFT) nor 'prompt'/'chosen'/'rejected' (preference)")


def message_text(messages: Iterable[dict[str, Any]]) -> str:
    """All text of the messages joined (to test for emptiness, hash, or show)."""
    out = []
    for m in messages:
        c = m.get("content")
        if isinstance(c, str):
            out.append(c)
        else:
            # Only strings: a checked row has nothing else, and an unchecked one must not stop a join.
            out.extend(t for p in c or [] if isinstance(p, dict) and isinstance(t := p.get("text"), str))
    return "".join(out)


def count_image_parts(messages: Iterable[dict[str, Any]]) -> int:
    n = 0
    for m in messages:
        c = m.get("content")
        if isinstance(c, list):
            n += sum(1 for p in c if isinstance(p, dict) and p.get("type") == "image")
    return n


def _check_messages(field: str, msgs: Any, need_assistant_last: bool) -> None:
    if not isinstance(msgs, list) or not msgs:
        raise RowError(f"'{field}' must be a non-empty list of messages")
    for i, m in enumerate(msgs):
        if not isinstance(m, dict) or m.get("role") not in ROLES:
            raise RowError(f"'{field}'[{i}] must be a message with role in {ROLES}")
        c = m.get("content")
        if isinstance(c, list):
            for p in c:
                if not isinstance(p, dict) or p.get("type") not in ("text", "image"):
                    raise RowError(
                        f"'{field}'[{i}] has a content part that is not {{'type': 'text'|'image'}}"
                    )
                if p["type"] == "text" and not isinstance(p.get("text"), str):
                    raise RowError(f"'{field}'[{i}] has a text part without a 'text' string")
                if p["type"] == "image" and "text" in p and not isinstance(p["text"], str):
                    raise RowError(f"'{field}'[{i}] has an image part whose 'text' is not a string")
        elif not isinstance(c, str):
            raise RowError(f"'{field}'[{i}] content must be a string or a list of parts")
    if need_assistant_last and msgs[-1]["role"] != "assistant":
        raise RowError(f"'{field}' must end with an assistant message")


def check_row(row: Any, base_dir: Path | None = None) -> str:
    """Raise RowError if ``row`` breaks the format; return its type (``"sft"``/``"pair"``).

    With ``base_dir``, also checks that every image file exists. Lengths are checked later by the
    tokenizing dataset, which knows the model's tokenizer.
    """
    if not isinstance(row, dict):
        raise RowError("row is not a JSON object")
    kind = row_type(row)
    if row.get("kind", "action") not in KINDS:
        raise RowError(f"'kind' must be one of {KINDS}, not {row.get('kind')!r}")
    if kind == "pair":
        for f in ("prompt", "chosen", "rejected"):
            if f not in row:
                raise RowError(f"preference row is missing '{f}'")
        if "kind" not in row:
            raise RowError("preference row is missing 'kind' ('action' or 'state')")
        _check_messages("prompt", row["prompt"], need_assistant_last=False)
        if row["prompt"][-1]["role"] == "assistant":
            raise RowError("'prompt' must not end with an assistant message")
        for f in ("chosen", "rejected"):
            _check_messages(f, row[f], need_assistant_last=True)
            if not message_text(row[f]).strip():
                raise RowError(f"'{f}' is empty")
        if message_text(row["chosen"]) == message_text(row["rejected"]):
            raise RowError("'chosen' and 'rejected' are identical")
        in_answers = count_image_parts(row["chosen"]) + count_image_parts(row["rejected"])
        if in_answers:
            raise RowError("images are allowed in the prompt only")
        n_parts = count_image_parts(row["prompt"])
    else:
        _check_messages("messages", row["messages"], need_assistant_last=True)
        if len(row["messages"]) < 2:
            raise RowError("'messages' needs a prompt turn before the assistant answer")
        if not message_text(row["messages"][-1:]).strip():
            raise RowError("the assistant answer in 'messages' is empty")
        n_parts = count_image_parts(row["messages"])
    images = row.get("images", [])
    if not isinstance(images, list) or not all(isinstance(p, str) and p for p in images):
        raise RowError("'images' must be a list of relative file paths")
    if len(images) != n_parts:
        raise RowError(f"{len(images)} path(s) in 'images' but {n_parts} image placeholder(s) in the prompt")
    if base_dir is not None:
        for p in images:
            if not (base_dir / p).is_file():
                raise RowError(f"image file not found: {p}")
    return kind


# ----------------------------------------------------------------------------------------- writing
class DataWriter:
    """Appends validated rows to the data directory's files; one JSON line per row, flushed."""

    def __init__(self, out_dir: str | Path) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._files: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> DataWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def save_image(self, image: Any, name: str) -> str:
        """Save a PIL image under ``images/`` and return its path relative to the directory."""
        rel = f"{IMAGE_DIR}/{name}"
        path = self.dir / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        image.save(path)
        return rel

    def write(self, row: dict[str, Any]) -> None:
        kind = check_row(row, self.dir)
        fname = SFT_FILE if kind == "sft" else PAIR_FILES[row["kind"]]
        fh = self._files.get(fname)
        if fh is None:
            fh = self._files[fname] = open(self.dir / fname, "a", encoding="utf-8")  # noqa: SIM115
        fh.write(json.dumps(row, ensure_ascii=False) + "\n")
        fh.flush()
        self.counts[fname] = self.counts.get(fname, 0) + 1

    def close(self) -> None:
        for fh in self._files.values():
            fh.close()
        self._files.clear()
