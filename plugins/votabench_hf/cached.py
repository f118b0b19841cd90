"""The ``hf`` policy's and judge's ``generate`` calls through the cache of model calls
(:mod:`votabench.policies.cache`).

A prompt's key is the checkpoint's content hash (every file of the directory, hashed once per file
version: :func:`votabench.policies.cache.checkpoint_digest`), the dtype and device kind it runs in
(greedy answers can differ between them), the rendered prompt (chat template applied), its image's
content hash, the generation settings (max new tokens, temperature, top-p, candidates per prompt, the
stop rule), and for sampled decoding the seed and the index of the draw. A batch's cached prompts are
answered from the cache and only the others go to ``generate``, in one call.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from votabench.policies.cache import CallCache, Draws, checkpoint_digest, image_digest, request_key
from votabench_hf.engine import Generation, LocalModel

KIND = "hf-generate"


class CachedGenerate:
    """``lm.generate_safely`` with the answers of ``cache`` (None: every prompt is generated)."""

    def __init__(self, lm: LocalModel, cache: CallCache | None, seed: int | None = None) -> None:
        self.lm, self.cache, self.seed = lm, cache, seed
        self.draws = Draws()
        self.identity: dict[str, Any] = {}
        if cache is not None:
            device = str(lm.device).split(":")[0]
            digest = checkpoint_digest(lm.source, cache)
            self.identity = {"checkpoint": digest, "dtype": str(lm.dtype), "device": device}

    def __call__(self, prompts: Sequence[str], images: Sequence[Any], **settings: Any) -> Generation:
        cache = self.cache
        if cache is None:
            return self.lm.generate_safely(prompts, images, **settings)
        t0 = time.perf_counter()
        sampled = float(settings.get("temperature") or 0.0) > 0.0
        ask = {**settings, "seed": self.seed if sampled else None}
        keys = []
        for prompt, image in zip(prompts, images, strict=True):
            request = {"prompt": prompt, "image": None if image is None else image_digest(image)}
            key = request_key(KIND, self.identity, request, ask)
            if sampled:
                key = request_key(KIND, self.identity, request, {**ask, "draw": self.draws.next(key)})
            keys.append(key)
        found = [_stored(cache.get(k)) for k in keys]
        todo = [i for i, f in enumerate(found) if f is None]
        lookup = time.perf_counter() - t0
        seconds = lookup
        if todo:
            gen = self.lm.generate_safely([prompts[i] for i in todo], [images[i] for i in todo], **settings)
            seconds += gen.seconds
            model = f"{self.lm.name} ({self.identity['checkpoint'][:12]})"
            for j, i in enumerate(todo):
                found[i] = (gen.texts[j], gen.prompt_tokens[j], gen.new_tokens[j])
                value = {"texts": gen.texts[j], "prompt_tokens": gen.prompt_tokens[j],
                         "new_tokens": gen.new_tokens[j]}  # fmt: skip
                cache.put(keys[i], value, kind=KIND, model=model)
        done = [f for f in found if f is not None]
        missed = set(todo)
        return Generation(
            [t for t, _, _ in done],
            [p for _, p, _ in done],
            [n for _, _, n in done],
            seconds,
            cached=[i not in missed for i in range(len(keys))],
        )

    def close(self) -> None:
        if self.cache is not None:
            self.cache.close()


def _stored(value: dict[str, Any] | None) -> tuple[list[str], int, list[int]] | None:
    if value is None:
        return None
    texts, prompt, new = value.get("texts"), value.get("prompt_tokens"), value.get("new_tokens")
    if not (isinstance(texts, list) and isinstance(prompt, int) and isinstance(new, list)):
        return None
    return [str(t) for t in texts], prompt, [int(n) for n in new]
