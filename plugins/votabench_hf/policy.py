"""``hf``: a local transformers planner (causal LM or VLM) by checkpoint path, batched over the lanes.

One ``generate`` call per runner step serves every active lane (left-padded; the latest image of each
lane goes through the model's processor). Greedy by default, as the reference evaluates open models;
``sample(inp, k, temperature)`` draws k candidates in one call for the tree-search collector. Answers
are parsed as the reference does; the remap/regen follow-ups (``parse_retries``) are batched too: one
extra ``generate`` per retry round for the lanes that need it, recorded in ``meta["retries"]``.

    votabench eval --policy hf --model ./checkpoints/d2po-final --observation image --lanes 16
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from votabench.errors import VotabenchError
from votabench.policies.base import AgentInput, PolicyOutput
from votabench.policies.parsing import REFERENCE_RETRIES, RetryFlow, parse_response
from votabench.policies.prompts import PromptBuilder
from votabench.policies.recipe import Recipe, read_checkpoint_recipe
from votabench.vocab import DEFAULT_PROMPT_MODE, parse_bool
from votabench.wording import opt

FOLLOW_UP_SYSTEM = "You are a helpful assistant."  # the reference's system message for follow-ups


def _coerce(name: str, value: Any, kind: type) -> Any:
    try:
        return parse_bool(value) if kind is bool else kind(value)
    except (TypeError, ValueError):
        raise VotabenchError(f"hf policy option {name} must be {kind.__name__}, got {value!r}") from None


class HFPolicy:
    """Options: model (checkpoint directory; required), prompt_mode (``icl`` | ``zero-shot`` | ``sft``;
    default: the mode the checkpoint was trained with, recorded in its ``votabench.json``, else ``icl``),
    template, device (``auto`` | ``cpu`` | ``cuda`` | ``cuda:N`` | ``mps``), dtype (``auto`` | ``float32`` |
    ``bfloat16`` | ``float16``), max_tokens (new tokens per answer, 1024 as the reference), temperature
    (0 = greedy), top_p, batch_size (prompts per ``generate``; default: all lanes), parse_retries (2),
    send_image (true), seed (for sampling), trust_remote_code, attn_implementation, allow_download (false:
    a ``model`` that is not a local directory nor in the hub cache fails at once), stop_at_answer (true:
    an answer ends once its ``Action:`` and ``Object:`` lines are complete).
    """

    name = "hf"

    def __init__(
        self,
        model: str | None = None,
        prompt_mode: str | None = None,
        template: str | None = None,
        device: str = "auto",
        dtype: str = "auto",
        max_tokens: int = 1024,
        temperature: float = 0.0,
        top_p: float | None = None,
        batch_size: int | None = None,
        parse_retries: int = REFERENCE_RETRIES,
        send_image: bool = True,
        seed: int = 0,
        trust_remote_code: bool = False,
        attn_implementation: str | None = None,
        allow_download: bool = False,
        stop_at_answer: bool = True,
    ) -> None:
        from votabench_hf.engine import LocalModel, ModelLoadError, resolve_model

        if model is None:
            raise ModelLoadError(
                f"the hf policy needs {opt('--model PATH', 'model=PATH')} (a checkpoint directory)"
            )
        allow = _coerce("allow_download", allow_download, bool)
        source = resolve_model(str(model), allow)
        if prompt_mode is None:
            recipe = read_checkpoint_recipe(source)
            prompt_mode = (recipe.prompt_mode if recipe is not None else None) or DEFAULT_PROMPT_MODE
        self.prompts = PromptBuilder(prompt_mode, template)
        self.max_tokens = _coerce("max_tokens", max_tokens, int)
        self.temperature = _coerce("temperature", temperature, float)
        self.top_p = None if top_p is None else _coerce("top_p", top_p, float)
        self.batch_size = None if batch_size is None else max(1, _coerce("batch_size", batch_size, int))
        self.parse_retries = _coerce("parse_retries", parse_retries, int)
        self.send_image = _coerce("send_image", send_image, bool)
        self.seed = _coerce("seed", seed, int)
        self.stop_at_answer = _coerce("stop_at_answer", stop_at_answer, bool)
        self.lm = LocalModel(
            str(source),
            device=device,
            dtype=dtype,
            trust_remote_code=_coerce("trust_remote_code", trust_remote_code, bool),
            attn_implementation=attn_implementation,
        )
        self.lm.name = str(model)
        self._torch_seed()

    @staticmethod
    def recorded_recipe(options: dict[str, Any]) -> Recipe | None:
        """The recipe the checkpoint in ``options["model"]`` was trained with (its ``votabench.json``),
        for ``votabench eval`` to use where the user set nothing. Reads one small file."""
        from votabench_hf.engine import cached_snapshot

        model = options.get("model")
        if not model:
            return None
        path = Path(str(model)).expanduser()
        if not path.is_dir():  # a hub id: only if it is in the local cache (looked up locally)
            path = cached_snapshot(str(model)) or path
        return read_checkpoint_recipe(path) if path.is_dir() else None

    def __repr__(self) -> str:
        return f"HFPolicy({self.lm!r}, prompt_mode={self.prompts.mode!r})"

    def _torch_seed(self) -> None:
        import torch

        torch.manual_seed(self.seed)

    # -------------------------------------------------------------------------------- Policy protocol
    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        if not inputs:
            return []
        prompts, images, texts = self._render(inputs)
        gen = self._generate(prompts, images, self.temperature, 1)
        raws = [t[0] for t in gen.texts]
        flows = [
            RetryFlow(raw, inp.observation.object_words, self.parse_retries)
            for raw, inp in zip(raws, inputs, strict=True)
        ]
        self._follow_ups(flows)
        outs = []
        for i, flow in enumerate(flows):
            meta = {
                **self.prompts.describe(),
                "prompt_tokens": gen.prompt_tokens[i],
                "new_tokens": gen.new_tokens[i][0],
                "batch": min(len(inputs), self.batch_size or len(inputs)),  # prompts per generate call
                "generate_s": round(gen.seconds, 4),
                "prompt_chars": len(texts[i]),
                **({"image": True} if images[i] is not None else {}),
                **flow.meta(),
            }
            p = flow.parsed
            outs.append(PolicyOutput(step=p.step, raw=raws[i], meta=meta, error=p.error))
        return outs

    def sample(self, inp: AgentInput, k: int, temperature: float) -> list[PolicyOutput]:
        """``k`` candidates at ``temperature`` from one ``generate`` (``num_return_sequences=k``)."""
        return self.sample_batch([inp], k, temperature)[0]

    def sample_batch(
        self, inputs: Sequence[AgentInput], k: int, temperature: float
    ) -> list[list[PolicyOutput]]:
        """``k`` candidates for each input, all prompts in one ``generate`` (``batch_size`` prompts per
        call); the tree-search collector batches nodes and episodes through this."""
        if not inputs:
            return []
        prompts, images, _ = self._render(inputs)
        gen = self._generate(prompts, images, float(temperature), int(k))
        described = self.prompts.describe()
        result = []
        for i, inp in enumerate(inputs):
            outs = []
            for j, raw in enumerate(gen.texts[i]):
                p = parse_response(raw, inp.observation.object_words)
                meta = {**described, "sample_index": j, "temperature": temperature,
                        "new_tokens": gen.new_tokens[i][j], "action": p.action, "object": p.object,
                        "reasoning": p.reasoning}  # fmt: skip
                outs.append(PolicyOutput(step=p.step, raw=raw, meta=meta, error=p.error))
            result.append(outs)
        return result

    def close(self) -> None:
        return None

    # -------------------------------------------------------------------------------- internals
    def _render(self, inputs: Sequence[AgentInput]) -> tuple[list[str], list[Any], list[str]]:
        texts = [self.prompts(inp) for inp in inputs]
        images = [
            inp.observation.image if (self.send_image and self.lm.vision) else None for inp in inputs
        ]  # fmt: skip
        prompts = [self.lm.render(t, im) for t, im in zip(texts, images, strict=True)]
        return prompts, images, texts

    def _generate(self, prompts: list[str], images: list[Any], temperature: float, k: int) -> Any:
        from votabench_hf.engine import Generation

        size = self.batch_size or len(prompts)
        parts = []
        for s in range(0, len(prompts), size):
            parts.append(
                self.lm.generate_safely(
                    prompts[s : s + size],
                    images[s : s + size],
                    max_new_tokens=self.max_tokens,
                    temperature=temperature,
                    k=k,
                    top_p=self.top_p,
                    stop_at_answer=self.stop_at_answer,
                )
            )
        if len(parts) == 1:
            return parts[0]
        return Generation(
            [t for g in parts for t in g.texts],
            [t for g in parts for t in g.prompt_tokens],
            [t for g in parts for t in g.new_tokens],
            sum(g.seconds for g in parts),
        )

    def _follow_ups(self, flows: list[RetryFlow]) -> None:
        """Batched remap/regen rounds: each round asks all lanes that still need it, in one generate."""
        while True:
            todo = [f for f in flows if f.pending is not None]
            if not todo:
                return
            prompts = [self.lm.render(f.pending or "", None, system=FOLLOW_UP_SYSTEM) for f in todo]
            try:
                gen = self._generate(prompts, [None] * len(todo), self.temperature, 1)
            except Exception as e:  # a failing follow-up must not lose the lanes' first answers
                for f in todo:
                    f.feed(None, error=f"follow-up generate failed: {type(e).__name__}: {e}")
                continue
            for f, texts in zip(todo, gen.texts, strict=True):
                f.feed(texts[0])
