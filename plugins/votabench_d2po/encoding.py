"""Rows to token ids through the model's own chat template and processor, once, before training.

Tokenization follows the usual convention (TRL's too): the prompt is the chat template applied with
``add_generation_prompt=True``; a response is what the template adds after it for the full conversation
(so end-of-turn tokens are trained). Images are expanded by the model's processor, so the prompt ids
already hold the right number of image tokens; the collator only adds the pixel tensors.

Rows that do not fit ``max_length`` are skipped and counted, or their prompt is cut on the left
(``truncation="prompt_left"``, text-only rows); see :mod:`votabench_d2po.config`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from votabench_d2po.data import DataReport, Row

KIND_IDS = {"action": 0, "state": 1}


@dataclass
class Example:
    """One tokenized row. SFT rows use ``chosen_ids`` for the answer and leave ``rejected_ids`` empty."""

    index: int  # position in the dataset (keys the reference log-prob cache)
    kind: int  # 0 action, 1 state
    prompt_ids: list[int]
    chosen_ids: list[int]
    rejected_ids: list[int] = field(default_factory=list)
    images: list[Path] = field(default_factory=list)
    source: str = ""

    @property
    def n_tokens(self) -> int:
        return 2 * len(self.prompt_ids) + len(self.chosen_ids) + len(self.rejected_ids)


class TooLong(Exception):
    pass


def _as_parts(messages: list[dict[str, Any]], vision: bool) -> list[dict[str, Any]]:
    """Normalize content: parts for VLM templates, plain strings for text-only templates."""
    out = []
    for m in messages:
        c = m["content"]
        if vision:
            parts = [{"type": "text", "text": c}] if isinstance(c, str) else c
            out.append({"role": m["role"], "content": parts})
        else:
            text = c if isinstance(c, str) else "".join(p.get("text", "") for p in c if p["type"] == "text")
            out.append({"role": m["role"], "content": text})
    return out


class Encoder:
    """Tokenizes rows for one model: ``processor`` is a tokenizer (text models) or a VLM processor."""

    def __init__(
        self,
        processor: Any,
        vision: bool,
        max_length: int,
        truncation: str = "skip",
        min_prompt_tokens: int = 16,
    ) -> None:
        self.processor = processor
        self.tokenizer = getattr(processor, "tokenizer", processor)
        self.vision = vision
        self.max_length = max_length
        self.truncation = truncation
        self.min_prompt_tokens = min_prompt_tokens

    # -- text of the conversation
    def _template(self, messages: list[dict[str, Any]], generation_prompt: bool) -> str:
        text: str = self.processor.apply_chat_template(
            _as_parts(messages, self.vision), tokenize=False, add_generation_prompt=generation_prompt
        )
        return text

    def _response_text(
        self, prompt: list[dict[str, Any]], prompt_text: str, answer: list[dict[str, Any]]
    ) -> str:
        full = self._template(prompt + answer, generation_prompt=False)
        if not full.startswith(prompt_text):
            raise ValueError("the chat template does not render the prompt as a prefix of the conversation")
        return full[len(prompt_text) :]

    def _ids(self, text: str) -> list[int]:
        ids: list[int] = self.tokenizer(text, add_special_tokens=False)["input_ids"]
        return ids

    def _prompt_ids(self, prompt_text: str, row: Row) -> list[int]:
        paths = row.image_paths()
        if not paths:
            return self._ids(prompt_text)
        if not self.vision:
            raise ValueError("row has images but the model is text-only")
        images = load_images(paths)
        enc = self.processor(text=[prompt_text], images=images, return_tensors="pt", add_special_tokens=False)
        ids: list[int] = enc["input_ids"][0].tolist()
        return ids

    # -- rows
    def encode_pair(self, row: Row, index: int) -> Example:
        d = row.data
        prompt_text = self._template(d["prompt"], generation_prompt=True)
        prompt_ids = self._prompt_ids(prompt_text, row)
        chosen = self._ids(self._response_text(d["prompt"], prompt_text, d["chosen"]))
        rejected = self._ids(self._response_text(d["prompt"], prompt_text, d["rejected"]))
        prompt_ids = self._fit(prompt_ids, max(len(chosen), len(rejected)), bool(row.image_paths()))
        return Example(index, KIND_IDS[row.kind], prompt_ids, chosen, rejected, row.image_paths(), row.source)

    def encode_sft(self, row: Row, index: int) -> Example:
        d = row.data
        if "messages" in d:  # an SFT row: the last message is the answer
            prompt, answer = d["messages"][:-1], d["messages"][-1:]
        else:  # a preference row (sft_target "chosen"): its chosen answer, as the pair encodes it
            prompt, answer = d["prompt"], d["chosen"]
        prompt_text = self._template(prompt, generation_prompt=True)
        prompt_ids = self._prompt_ids(prompt_text, row)
        response = self._ids(self._response_text(prompt, prompt_text, answer))
        prompt_ids = self._fit(prompt_ids, len(response), bool(row.image_paths()))
        return Example(index, KIND_IDS[row.kind], prompt_ids, response, [], row.image_paths(), row.source)

    def _fit(self, prompt_ids: list[int], response_len: int, has_images: bool) -> list[int]:
        total = len(prompt_ids) + response_len
        if total <= self.max_length:
            return prompt_ids
        room = self.max_length - response_len
        if self.truncation == "prompt_left" and not has_images and room >= self.min_prompt_tokens:
            return prompt_ids[len(prompt_ids) - room :]
        raise TooLong(f"too long ({total} tokens > max_length {self.max_length})")

    def encode_all(self, rows: list[Row], sft: bool, report: DataReport) -> list[Example]:
        """Encode rows, skipping (and counting in ``report``) those that fail or do not fit."""
        out: list[Example] = []
        for row in rows:
            try:
                ex = (self.encode_sft if sft else self.encode_pair)(row, len(out))
            except TooLong as e:
                report.skip(row.source, "too long", str(e))
                report.kept[row.kind] -= 1
                continue
            except (ValueError, OSError) as e:
                report.skip(row.source, "cannot encode", f"cannot encode: {e}")
                report.kept[row.kind] -= 1
                continue
            out.append(ex)
        return out


def load_images(paths: list[Path]) -> list[Any]:
    from PIL import Image

    images = []
    for p in paths:
        with Image.open(p) as im:
            images.append(im.convert("RGB"))
    return images
