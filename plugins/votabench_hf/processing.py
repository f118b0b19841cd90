"""Load a checkpoint's text/image processor, also where transformers' own processor cannot be built.

transformers 5.x builds the Qwen2-VL processor with a video processor that needs torchvision, so
``AutoProcessor`` fails on machines without it (the CPU torch wheel has none) even for image-only use.
``load_processor`` tries ``AutoProcessor`` first and otherwise assembles :class:`ImageTokenProcessor`
from ``AutoTokenizer`` and ``AutoImageProcessor`` (the PIL backend): it expands each image placeholder
into one token per merged patch, exactly as the Qwen2-VL family's processor does, and returns the same
tensors (``input_ids``, ``attention_mask``, ``pixel_values``, ``image_grid_thw``, ``mm_token_type_ids``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


class ImageTokenProcessor:
    """Tokenizer + image processor for models whose processor expands one image token per merged patch."""

    def __init__(self, tokenizer: Any, image_processor: Any, image_token: str = "<|image_pad|>") -> None:
        self.tokenizer = tokenizer
        self.image_processor = image_processor
        self.image_token = image_token
        self.image_token_id = tokenizer.convert_tokens_to_ids(image_token)
        if self.image_token_id is None or self.image_token_id == tokenizer.unk_token_id:
            raise ValueError(f"the tokenizer has no image token {image_token!r}")
        merge = getattr(image_processor, "merge_size", None)
        if not isinstance(merge, int):
            raise ValueError(
                f"{type(image_processor).__name__} has no merge_size: only the Qwen2-VL processor family is "
                "supported without torchvision; install torchvision to use this model's own processor"
            )
        self.merge_size = merge

    @property
    def chat_template(self) -> str | None:
        return getattr(self.tokenizer, "chat_template", None)

    def apply_chat_template(self, messages: list[dict[str, Any]], **kwargs: Any) -> Any:
        return self.tokenizer.apply_chat_template(messages, **kwargs)

    def batch_decode(self, *args: Any, **kwargs: Any) -> list[str]:
        texts: list[str] = self.tokenizer.batch_decode(*args, **kwargs)
        return texts

    def save_pretrained(self, path: str | Path, **kwargs: Any) -> None:
        """Both parts, as a processor saves them (the Trainer's ``processing_class`` calls this)."""
        self.tokenizer.save_pretrained(path, **kwargs)
        self.image_processor.save_pretrained(path, **kwargs)

    def __call__(
        self,
        text: str | list[str],
        images: list[Any] | None = None,
        padding: bool = True,
        return_tensors: str = "pt",
        **kwargs: Any,
    ) -> Any:
        from transformers import BatchFeature

        texts = [text] if isinstance(text, str) else list(text)
        features: dict[str, Any] = {}
        if images:
            features = dict(self.image_processor(images=images, return_tensors=return_tensors))
            counts = [int(g.prod()) // self.merge_size**2 for g in features["image_grid_thw"]]
            texts = self._expand(texts, counts)
        enc = self.tokenizer(texts, padding=padding, return_tensors=return_tensors, **kwargs)
        features.update(enc)
        features["mm_token_type_ids"] = (enc["input_ids"] == self.image_token_id).long()
        return BatchFeature(features, tensor_type=None)

    def _expand(self, texts: list[str], counts: list[int]) -> list[str]:
        marker = "\0image\0"  # two-phase replace: expanded runs must not be matched again
        it = iter(counts)
        out = []
        for t in texts:
            pieces = t.split(self.image_token)
            expanded = pieces[0]
            for piece in pieces[1:]:
                try:
                    n = next(it)
                except StopIteration:
                    raise ValueError("more image placeholders in the text than images given") from None
                expanded += marker * n + piece
            out.append(expanded.replace(marker, self.image_token))
        if next(it, None) is not None:
            raise ValueError("more images given than image placeholders in the text")
        return out


def _chat_template_file(path: Path) -> str | None:
    if (path / "chat_template.jinja").is_file():
        return (path / "chat_template.jinja").read_text()
    if (path / "chat_template.json").is_file():
        template: str | None = json.loads((path / "chat_template.json").read_text()).get("chat_template")
        return template
    return None


def load_processor(path: str | Path, *, vision: bool) -> Any:
    """The processor for a checkpoint: a tokenizer for text models, an image+text processor for VLMs.

    The result always has ``apply_chat_template``, ``batch_decode``, ``tokenizer`` (for tokenizers:
    itself) and is callable as ``proc(text=[...], images=[...] | None, padding=True, return_tensors="pt")``.
    """
    from transformers import AutoImageProcessor, AutoProcessor, AutoTokenizer

    path = Path(path)
    if not vision:
        tok = AutoTokenizer.from_pretrained(path)
        if not getattr(tok, "chat_template", None):
            tok.chat_template = _chat_template_file(path)
        tok.tokenizer = tok  # the same attribute a processor has, so callers need no branch
        return tok
    try:
        return AutoProcessor.from_pretrained(path)  # type: ignore[no-untyped-call]  # unannotated in transformers
    except ImportError as e:
        if "torchvision" not in str(e).lower():
            raise
    tok = AutoTokenizer.from_pretrained(path)
    if not getattr(tok, "chat_template", None):
        tok.chat_template = _chat_template_file(path)
    image_processor = AutoImageProcessor.from_pretrained(path, backend="pil")
    return ImageTokenProcessor(tok, image_processor, getattr(tok, "image_token", None) or "<|image_pad|>")
