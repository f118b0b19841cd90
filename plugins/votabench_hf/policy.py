"""``hf``: a local transformers planner (causal LM or VLM) by checkpoint path, batched over the lanes.

One ``generate`` call per runner step serves every active lane (left-padded; the latest image of each
lane goes through the model's processor). Greedy by default, as the reference evaluates open models;
``sample(inp, k, temperature)`` draws k candidates in one call for the tree-search collector. Answers
are parsed as the reference does; the remap/regen follow-ups (``parse_retries``) are batched too: one
extra ``generate`` per retry round for the lanes that need it, recorded in ``meta["retries"]``.

    votabench eval --policy hf --model ./checkpoints/d2po-final --observation image --lanes 16
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from votabench.errors import VotabenchError
from votabench.policies.base import AgentInput, PolicyOutput
from votabench.policies.cache import open_active
from votabench.policies.calls import call_entry
from votabench.policies.parsing import REFERENCE_RETRIES, RetryFlow, follow_up_cap, parse_response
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
    an answer ends once its ``Action:`` and ``Object:`` lines are complete), follow_up_tokens (new
    tokens per remap/regen answer; default: ``max_tokens``, the reference protocol; a small cap such as
    32 is enough for the one-line answer a follow-up asks for, see docs/models.md), system_prompt (none,
    as the reference sends open models: a system message before each planner prompt, where the chat
    template renders one). ``model`` may also be a GGUF file or a folder holding one (converted once, cached).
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
        follow_up_tokens: int | None = None,
        system_prompt: str | None = None,
    ) -> None:
        from votabench_hf.engine import LocalModel, resolve_model
        from votabench_hf.errors import ModelLoadError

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
        self.follow_up_tokens = follow_up_cap(follow_up_tokens, self.max_tokens)
        self.system_prompt = None if system_prompt is None else str(system_prompt)
        self.lm = LocalModel(
            str(source),
            device=device,
            dtype=dtype,
            trust_remote_code=_coerce("trust_remote_code", trust_remote_code, bool),
            attn_implementation=attn_implementation,
        )
        self.lm.name = str(model)
        self._torch_seed()
        from votabench_hf.cached import CachedGenerate

        self.gen = CachedGenerate(self.lm, open_active(), self.seed)  # the cache of model calls, if asked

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

    @staticmethod
    def provenance(options: dict[str, Any]) -> dict[str, Any]:
        """What the run's manifest records about the model: its checkpoint folder, its chat template's
        sha256 and, for a GGUF file, that file's sha256 (converting it on first use)."""
        from votabench_hf.engine import provenance

        model = options.get("model")
        allow = _coerce("allow_download", options.get("allow_download", False), bool)
        return provenance(str(model), allow) if model else {}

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
        calls = [[_call(gen, i)] for i in range(len(inputs))]
        follow_up_s = self._follow_ups(flows, calls)
        outs = []
        for i, flow in enumerate(flows):
            meta = {
                **self.prompts.describe(),
                "prompt_tokens": gen.prompt_tokens[i],
                "new_tokens": gen.new_tokens[i][0],
                "batch": min(len(inputs), self.batch_size or len(inputs)),  # prompts per generate call
                "generate_s": round(gen.seconds, 4),
                "prompt_chars": len(texts[i]),
                # the exact text tokenized, and the chat template that made it (the manifest has it too)
                "prompt_sha256": hashlib.sha256(prompts[i].encode()).hexdigest(),
                "chat_template_sha256": self.lm.chat_template_sha256,
                **({"image": True} if images[i] is not None else {}),
                **({"follow_up_s": round(follow_up_s[i], 4)} if flow.exchanges else {}),
                **({"system_dropped": True} if self._drops_system(flow) else {}),
                **flow.meta(),
                "calls": calls[i],
            }
            if gen.cached is not None:
                meta["cached"] = all(c.get("cached") for c in calls[i])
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
                        "reasoning": p.reasoning, "calls": [_call(gen, i)] if j == 0 else []}  # fmt: skip
                outs.append(PolicyOutput(step=p.step, raw=raw, meta=meta, error=p.error))
            result.append(outs)
        return result

    def close(self) -> None:
        self.gen.close()

    # -------------------------------------------------------------------------------- internals
    def _render(self, inputs: Sequence[AgentInput]) -> tuple[list[str], list[Any], list[str]]:
        texts = [self.prompts(inp) for inp in inputs]
        images = [
            inp.observation.image if (self.send_image and self.lm.vision) else None for inp in inputs
        ]  # fmt: skip
        prompts = [self.lm.render(t, im, self.system_prompt) for t, im in zip(texts, images, strict=True)]
        return prompts, images, texts

    def _generate(
        self, prompts: list[str], images: list[Any], temperature: float, k: int, max_tokens: int | None = None
    ) -> Any:
        from votabench_hf.engine import Generation

        size = self.batch_size or len(prompts)
        parts = []
        for s in range(0, len(prompts), size):
            parts.append(
                self.gen(
                    prompts[s : s + size],
                    images[s : s + size],
                    max_new_tokens=self.max_tokens if max_tokens is None else max_tokens,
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
            None if parts[0].cached is None else [c for g in parts for c in g.cached or []],
        )

    def _drops_system(self, flow: RetryFlow) -> bool:
        """Whether a system message meant for this answer (the option, or the follow-ups') went unrendered."""
        return not self.lm.system_supported and bool(self.system_prompt or flow.exchanges)

    def _follow_ups(self, flows: list[RetryFlow], calls: list[list[dict[str, Any]]]) -> list[float]:
        """Batched remap/regen rounds: each round asks all lanes that still need it, in one generate
        (each call's cost appended to its lane's ``calls``). Returns per lane the seconds of the rounds
        it took part in (what its follow-ups cost)."""
        seconds = [0.0] * len(flows)
        while True:
            todo = [i for i, f in enumerate(flows) if f.pending is not None]
            if not todo:
                return seconds
            prompts = [self.lm.render(flows[i].pending or "", None, system=FOLLOW_UP_SYSTEM) for i in todo]
            try:
                cap = self.follow_up_tokens
                gen = self._generate(prompts, [None] * len(todo), self.temperature, 1, cap)
            except Exception as e:  # a failing follow-up must not lose the lanes' first answers
                for i in todo:
                    flows[i].feed(None, error=f"follow-up generate failed: {type(e).__name__}: {e}")
                continue
            for j, (i, texts) in enumerate(zip(todo, gen.texts, strict=True)):
                flows[i].feed(texts[0])
                flows[i].exchanges[-1].update(max_new_tokens=cap, new_tokens=gen.new_tokens[j][0])
                calls[i].append(_call(gen, j))
                seconds[i] += gen.seconds


def _call(gen: Any, i: int) -> dict[str, Any]:
    """What prompt ``i`` of a ``generate`` cost (:mod:`votabench.policies.calls`): the tokenizer's counts
    of its prompt and of its first answer's new tokens, the batch's time (a cache hit's: the lookup's)."""
    cached = None if gen.cached is None else gen.cached[i]
    return call_entry(gen.prompt_tokens[i], gen.new_tokens[i][0], gen.seconds, cached)
