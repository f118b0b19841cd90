"""Batches of tokenized examples, for text models and the VLM families the paper trains.

Layout of a preference batch of B pairs: 2B sequences, ``[prompt+chosen_1 .. prompt+chosen_B,
prompt+rejected_1 .. prompt+rejected_B]``, so one forward scores both answers. Sequences are padded on
the **left**, so every answer ends at the last position and all answer tokens lie in the last K
positions (K = longest answer): the model is asked for only K+1 logits (``logits_to_keep``), which
keeps the [tokens × vocabulary] tensor small when prompts are long (images, history). Position ids
are passed so left padding does not shift them (Qwen2-VL computes its own M-RoPE ids from the mask).

Families (by ``config.model_type``):

* ``text``: any causal LM.
* ``qwen2_vl`` (Qwen2-VL, Qwen2.5-VL): ``pixel_values`` + ``image_grid_thw`` (+ ``mm_token_type_ids``).
* ``llava_next`` (LLaVA-1.6): ``pixel_values`` [images, patches, 3, H, W] + ``image_sizes``.
* ``mllama`` (Llama-3.2-Vision): ``pixel_values`` per row, ``aspect_ratio_ids``/``_mask`` and a
  ``cross_attention_mask`` computed over the whole sequence, so the answer tokens (after the prompt's
  image token) attend to the image too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from votabench_d2po.encoding import Example, load_images

QWEN2_VL_TYPES = ("qwen2_vl", "qwen2_5_vl")


def family_of(model_type: str) -> str:
    if model_type in QWEN2_VL_TYPES:
        return "qwen2_vl"
    if model_type in ("llava_next", "mllama"):
        return model_type
    return "text"


def pad_left(seqs: list[list[int]], pad_id: int) -> tuple[torch.Tensor, torch.Tensor]:
    t = max(len(s) for s in seqs)
    ids = torch.full((len(seqs), t), pad_id, dtype=torch.long)
    mask = torch.zeros((len(seqs), t), dtype=torch.long)
    for i, s in enumerate(seqs):
        if s:
            ids[i, t - len(s) :] = torch.tensor(s, dtype=torch.long)
            mask[i, t - len(s) :] = 1
    return ids, mask


def positions(mask: torch.Tensor) -> torch.Tensor:
    return (mask.cumsum(-1) - 1).clamp(min=0)


@dataclass
class VisionInputs:
    """Builds a family's model inputs for a batch of sequences (images per sequence, in order)."""

    family: str
    processor: Any

    @property
    def image_processor(self) -> Any:
        return self.processor.image_processor

    def image_token_id(self) -> int:
        tok = getattr(self.processor, "tokenizer", self.processor)
        token = getattr(self.processor, "image_token", None) or {
            "qwen2_vl": "<|image_pad|>",
            "llava_next": "<image>",
            "mllama": "<|image|>",
        }.get(self.family)
        token_id: int = tok.convert_tokens_to_ids(token)
        return token_id

    def __call__(self, ids: torch.Tensor, mask: torch.Tensor, images: list[list[Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        has_images = any(images)
        if self.family == "text":
            out["position_ids"] = positions(mask)
        elif self.family == "qwen2_vl":
            out["mm_token_type_ids"] = (ids == self.image_token_id()).long()
            if has_images:
                flat = [im for row in images for im in row]
                px = self.image_processor(images=flat, return_tensors="pt")
                out["pixel_values"], out["image_grid_thw"] = px["pixel_values"], px["image_grid_thw"]
            else:  # no M-RoPE to compute: give 1-D positions on all three axes
                out["position_ids"] = positions(mask).unsqueeze(0).expand(3, -1, -1)
        elif self.family == "llava_next":
            out["position_ids"] = positions(mask)
            if has_images:
                flat = [im for row in images for im in row]
                px = self.image_processor(images=flat, return_tensors="pt")
                out["pixel_values"], out["image_sizes"] = px["pixel_values"], px["image_sizes"]
        elif self.family == "mllama":
            out["position_ids"] = positions(mask)
            if has_images:
                out.update(self._mllama(ids, images))
        else:
            raise ValueError(f"unknown model family {self.family!r}")
        return out

    def _mllama(self, ids: torch.Tensor, images: list[list[Any]]) -> dict[str, Any]:
        from transformers.models.mllama.processing_mllama import (
            convert_sparse_cross_attention_mask_to_dense,
            get_cross_attention_token_mask,
        )

        if not all(images):
            raise ValueError("an Mllama batch must have images in every row or in none")
        px = self.image_processor(images=images, return_tensors="pt")
        token = self.image_token_id()
        sparse = [get_cross_attention_token_mask(row.tolist(), token) for row in ids]
        dense = convert_sparse_cross_attention_mask_to_dense(
            sparse,
            num_tiles=px["num_tiles"],
            max_num_tiles=self.image_processor.max_image_tiles,
            length=ids.shape[1],
        )
        return {
            "pixel_values": px["pixel_values"],
            "aspect_ratio_ids": px["aspect_ratio_ids"],
            "aspect_ratio_mask": px["aspect_ratio_mask"],
            "cross_attention_mask": torch.as_tensor(dense),
        }


def _completion(answer_lens: list[int], ids: torch.Tensor) -> dict[str, torch.Tensor]:
    """Targets of the last K positions (K = longest answer) and the mask of answer tokens among them."""
    k = max(answer_lens)
    targets = ids[:, ids.shape[1] - k :].clone()
    cmask = torch.zeros((len(answer_lens), k), dtype=torch.float32)
    for i, n in enumerate(answer_lens):
        cmask[i, k - n :] = 1.0
    return {"completion_ids": targets, "completion_mask": cmask}


class PreferenceCollator:
    """Examples -> one batch of 2B sequences (chosen then rejected), with kind and dataset index."""

    def __init__(self, vision: VisionInputs, pad_id: int) -> None:
        self.vision = vision
        self.pad_id = pad_id

    def __call__(self, examples: list[Example]) -> dict[str, Any]:
        seqs = [e.prompt_ids + e.chosen_ids for e in examples] + [
            e.prompt_ids + e.rejected_ids for e in examples
        ]
        answer_lens = [len(e.chosen_ids) for e in examples] + [len(e.rejected_ids) for e in examples]
        ids, mask = pad_left(seqs, self.pad_id)
        images = [load_images(e.images) for e in examples]
        batch: dict[str, Any] = {"input_ids": ids, "attention_mask": mask}
        batch.update(self.vision(ids, mask, images + images))
        batch.update(_completion(answer_lens, ids))
        batch["kind"] = torch.tensor([e.kind for e in examples], dtype=torch.long)
        batch["index"] = torch.tensor([e.index for e in examples], dtype=torch.long)
        return batch


class SFTCollator:
    """Examples -> prompt+answer sequences; the loss covers the answer tokens only."""

    def __init__(self, vision: VisionInputs, pad_id: int) -> None:
        self.vision = vision
        self.pad_id = pad_id

    def __call__(self, examples: list[Example]) -> dict[str, Any]:
        seqs = [e.prompt_ids + e.chosen_ids for e in examples]
        ids, mask = pad_left(seqs, self.pad_id)
        batch: dict[str, Any] = {"input_ids": ids, "attention_mask": mask}
        batch.update(self.vision(ids, mask, [load_images(e.images) for e in examples]))
        batch.update(_completion([len(e.chosen_ids) for e in examples], ids))
        batch["kind"] = torch.tensor([e.kind for e in examples], dtype=torch.long)
        batch["index"] = torch.tensor([e.index for e in examples], dtype=torch.long)
        return batch
