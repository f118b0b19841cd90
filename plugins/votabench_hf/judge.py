"""``hf`` judge: a local transformers model rates candidate steps 1-5 for goal progress, batched.

Same prompt and score extraction as the ``openai`` judge (``prompts.build_judge_prompt``,
``parsing.extract_score``); one greedy ``generate`` for all requests of a call. Not a privileged judge:
it sees the episode's view and the step's result, never the upstream plan or the true state.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from votabench.errors import VotabenchError
from votabench.policies.base import JudgeRequest
from votabench.policies.cache import open_active
from votabench.policies.parsing import extract_score
from votabench.policies.prompts import JUDGE_PLACEHOLDERS, build_judge_prompt, load_template
from votabench.vocab import parse_bool


def _bool(name: str, value: object) -> bool:
    try:
        return parse_bool(value)
    except ValueError:
        raise VotabenchError(f"hf judge option {name} must be true or false, got {value!r}") from None


class HFJudge:
    """Options: model (checkpoint directory, or a GGUF file or a folder holding one: converted once,
    cached), device, dtype, max_tokens (256), template, send_image, trust_remote_code, allow_download
    (false: a model that is not a local directory fails at once)."""

    name = "hf"

    def __init__(
        self,
        model: str | None = None,
        device: str = "auto",
        dtype: str = "auto",
        max_tokens: int = 256,
        template: str | Path | None = None,
        send_image: bool = True,
        trust_remote_code: bool = False,
        allow_download: bool = False,
    ) -> None:
        from votabench_hf.engine import LocalModel
        from votabench_hf.errors import ModelLoadError

        if model is None:
            raise ModelLoadError("the hf judge needs model=PATH (a checkpoint directory)")
        send_image = _bool("send_image", send_image)
        self.lm = LocalModel(
            str(model),
            device=device,
            dtype=dtype,
            trust_remote_code=_bool("trust_remote_code", trust_remote_code),
            allow_download=_bool("allow_download", allow_download),
        )
        self.max_tokens = int(max_tokens)
        self.template = load_template(template, JUDGE_PLACEHOLDERS) if template is not None else None
        self.send_image = send_image
        self.last_raw: list[str] = []
        from votabench_hf.cached import CachedGenerate

        self.gen = CachedGenerate(self.lm, open_active())  # the cache of model calls, when asked for

    @staticmethod
    def provenance(options: dict[str, Any]) -> dict[str, Any]:
        """What a collection's manifest records about the judge's model (as the ``hf`` policy's)."""
        from votabench_hf.engine import provenance

        model = options.get("model")
        if not model:
            return {}
        return provenance(str(model), _bool("allow_download", options.get("allow_download", False)))

    def score(self, requests: Sequence[JudgeRequest]) -> list[float | None]:
        if not requests:
            return []
        images = [r.image if (self.send_image and self.lm.vision) else None for r in requests]
        prompts = [
            self.lm.render(
                build_judge_prompt(r.episode.instruction, r.history, r.step, r.feedback, r.state_text,
                                   template=self.template, world="text" if im is None else "image"),
                im,
            )
            for r, im in zip(requests, images, strict=True)
        ]  # fmt: skip
        gen = self.gen(prompts, images, max_new_tokens=self.max_tokens, temperature=0.0)
        self.last_raw = [t[0] for t in gen.texts]
        return [extract_score(t) for t in self.last_raw]

    def close(self) -> None:
        self.gen.close()
