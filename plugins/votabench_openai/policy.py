"""``openai``: a planner served by any OpenAI-compatible chat-completions endpoint (vLLM, SGLang, OpenAI).

Per runner step, every active lane's request is sent at once (at most ``concurrency`` in flight): the
latest image as a base64 data URL, then the text prompt, in one user message. Answers are parsed as
the reference does (:mod:`votabench.policies.parsing`); unusable answers get the reference's remap/regen
follow-ups (``parse_retries``, recorded in ``meta["retries"]``, never steps). A network or server
failure after retries is a recorded failure of that lane's step, not an exception.

    votabench eval --policy openai --model Qwen/Qwen2-VL-7B-Instruct --base-url http://localhost:8000/v1 \\
        --observation image --concurrency 16
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine, Sequence
from typing import Any

from pydantic import Field, field_validator

from votabench.policies.base import AgentInput, PolicyOutput
from votabench.policies.cache import open_active
from votabench.policies.calls import from_usage
from votabench.policies.parsing import REFERENCE_RETRIES, RetryFlow, parse_response
from votabench.policies.prompts import PromptBuilder
from votabench.vocab import DEFAULT_PROMPT_MODE
from votabench_openai.cached import CachedChat
from votabench_openai.client import (
    DEFAULT_MAX_RESPONSE_BYTES,
    Bool,
    ChatClient,
    ChatResult,
    ImageURLs,
    RequestSettings,
    check,
    user_message,
)


class _PolicySettings(RequestSettings):
    parse_retries: int = REFERENCE_RETRIES
    image_format: str = "PNG"
    seed: int | None = None
    extra_body: dict[str, Any] | None = None
    preflight: Bool = True
    follow_up_tokens: int | None = Field(None, ge=1)

    @field_validator("image_format", mode="before")
    @classmethod
    def _format(cls, v: Any) -> str:
        if str(v).upper() not in ("PNG", "JPEG"):
            raise ValueError(f"image_format must be PNG or JPEG, got {v!r}")
        return str(v).upper()

    @field_validator("extra_body", mode="before")
    @classmethod
    def _object(cls, v: Any) -> Any:
        if v is not None and not isinstance(v, dict):
            raise ValueError(f"extra_body must be a JSON object, got {v!r}")
        return v


# The reference sends its follow-ups with this system message.
FOLLOW_UP_SYSTEM = "You are a helpful assistant."


async def _guarded(coro: Coroutine[Any, Any, PolicyOutput]) -> PolicyOutput:
    """One lane's answer; a bug or an unexpected input in that lane becomes its recorded failure."""
    try:
        return await coro
    except Exception as e:
        return PolicyOutput(step="", error=f"openai policy: {type(e).__name__}: {e}")


def _call(res: ChatResult) -> dict[str, Any]:
    """What one request cost (:mod:`votabench.policies.calls`): the server's ``usage``, the latency."""
    return from_usage((res.response or {}).get("usage"), res.latency_s, res.cached)


def _infra(res: ChatResult) -> bool:
    """A failed request whose cause is the server or the network (:attr:`ChatResult.infra`): the runner
    records the episode as a retryable infra error rather than as the model's invalid output."""
    return res.infra


class OpenAIPolicy:
    """Chat-completions planner. Options (all also settable with ``--policy-arg key=value``):

    model, base_url (default ``$OPENAI_BASE_URL`` or OpenAI's), temperature (0), max_tokens (1024),
    prompt_mode (``icl`` | ``zero-shot`` | ``sft``), template (a template file), concurrency (8),
    timeout (60 s: a total deadline per HTTP attempt, the whole answer included), max_retries (4 HTTP
    retries), max_response_bytes (1 MiB: a longer answer is abandoned and the request fails, never
    stored or sent back in a follow-up), parse_retries (2 = the reference's
    remap/regen flow; 0 = none), api_key_env (``OPENAI_API_KEY``), system_prompt (none, as the reference
    does for open models), send_image (true), image_format (``PNG`` | ``JPEG``), seed, preflight (true:
    check once at start that the server answers, so a wrong URL is one clear error, not a run of failures),
    extra_body (a JSON object merged into every request, e.g. vLLM's ``{"top_k": 20}``), follow_up_tokens
    (``max_tokens`` of remap/regen requests; default: ``max_tokens``, the reference protocol).
    """

    name = "openai"

    def __init__(
        self,
        model: str | None = None,
        base_url: str | None = None,
        temperature: float = 0.0,
        max_tokens: int = 1024,
        prompt_mode: str = DEFAULT_PROMPT_MODE,
        template: str | None = None,
        concurrency: int = 8,
        timeout: float = 60.0,
        max_retries: int = 4,
        parse_retries: int = REFERENCE_RETRIES,
        api_key_env: str = "OPENAI_API_KEY",
        system_prompt: str | None = None,
        send_image: bool = True,
        image_format: str = "PNG",
        seed: int | None = None,
        backoff: float = 0.5,
        preflight: bool = True,
        max_response_bytes: int = DEFAULT_MAX_RESPONSE_BYTES,
        extra_body: dict[str, Any] | None = None,
        follow_up_tokens: int | None = None,
    ) -> None:
        self.client = ChatClient(
            base_url,
            model,
            concurrency=concurrency,
            timeout=timeout,
            max_retries=max_retries,
            backoff=backoff,
            api_key_env=api_key_env,
            max_response_bytes=max_response_bytes,
        )
        try:
            o = check(
                _PolicySettings,
                temperature=temperature,
                max_tokens=max_tokens,
                send_image=send_image,
                parse_retries=parse_retries,
                image_format=image_format,
                seed=seed,
                extra_body=extra_body,
                preflight=preflight,
                follow_up_tokens=follow_up_tokens,
            )
        except BaseException:
            self.client.close()
            raise
        self.temperature, self.max_tokens, self.send_image = o.temperature, o.max_tokens, o.send_image
        self.parse_retries, self.image_format, self.seed = o.parse_retries, o.image_format, o.seed
        self.system_prompt = system_prompt
        self.extra_body = dict(o.extra_body or {})
        self.follow_up_tokens = self.max_tokens if o.follow_up_tokens is None else o.follow_up_tokens
        self.prompts = PromptBuilder(prompt_mode, template)
        self.calls = CachedChat(self.client, open_active())  # the cache of model calls, when asked for
        self.images = ImageURLs(self.image_format)
        if o.preflight:
            try:
                self.client.preflight()
            except BaseException:
                self.close()
                raise

    def __repr__(self) -> str:
        return f"OpenAIPolicy({self.client!r}, prompt_mode={self.prompts.mode!r})"

    @staticmethod
    def resolved_config(options: dict[str, Any]) -> dict[str, Any]:
        """What a run with ``options`` talks to, for its manifest (a resume refuses another): the model as
        the server reports it, the base URL's identity (:meth:`ChatClient.resolved`). Asks the server's
        ``/models`` once, as the preflight does (not with ``preflight=false``: then only the options'
        model and the URL), with the preflight's clear error when the server cannot be reached."""
        client = ChatClient(
            options.get("base_url"),
            options.get("model"),
            timeout=options.get("timeout", 60.0),
            api_key_env=options.get("api_key_env", "OPENAI_API_KEY"),
            max_response_bytes=options.get("max_response_bytes", DEFAULT_MAX_RESPONSE_BYTES),
        )
        try:
            if check(_PolicySettings, preflight=options.get("preflight", True)).preflight:
                client.preflight()
            return client.resolved()
        finally:
            client.close()

    # -------------------------------------------------------------------------------- Policy protocol
    def reset(self, episodes: Sequence[Any]) -> None:
        return None  # stateless: every prompt carries the episode's history

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        # Prompts and images are made here, on the caller's thread: on the client's loop each image's
        # encoding would hold up every lane's I/O.
        return self.client.run([_guarded(self._act_one(inp, self._prepared(inp))) for inp in inputs])

    def sample(self, inp: AgentInput, k: int, temperature: float) -> list[PolicyOutput]:
        """``k`` candidate steps at ``temperature`` (one request with ``n=k``; k requests if refused)."""
        return self.client.run([self._sample(inp, self._messages(inp), int(k), float(temperature))])[0]

    def close(self) -> None:
        self.client.close()
        self.calls.close()

    # -------------------------------------------------------------------------------- internals
    def _messages(self, inp: AgentInput) -> tuple[list[dict[str, Any]], str]:
        prompt = self.prompts(inp)
        image = inp.observation.image if self.send_image else None
        msgs: list[dict[str, Any]] = []
        if self.system_prompt:
            msgs.append({"role": "system", "content": self.system_prompt})
        msgs.append(user_message(prompt, image, self.image_format, self.images))
        return msgs, prompt

    def _prepared(self, inp: AgentInput) -> tuple[list[dict[str, Any]], str] | Exception:
        """:meth:`_messages`, or the error that makes this lane's recorded failure (in :func:`_guarded`)."""
        try:
            return self._messages(inp)
        except Exception as e:
            return e

    def _params(
        self,
        temperature: float | None = None,
        n: int | None = None,
        offset: int = 0,
        max_tokens: int | None = None,
    ) -> dict[str, Any]:
        return {
            **self.extra_body,
            "temperature": self.temperature if temperature is None else temperature,
            "max_tokens": self.max_tokens if max_tokens is None else max_tokens,
            "seed": None if self.seed is None else self.seed + offset,
            "n": n,
        }

    def _base_meta(self, inp: AgentInput, prompt: str, res: ChatResult) -> dict[str, Any]:
        meta = {**self.prompts.describe(), **res.meta(), "prompt_chars": len(prompt)}
        meta["calls"] = [_call(res)]
        if inp.observation.image is not None and self.send_image:
            meta["image"] = True
        return meta

    async def _act_one(
        self, inp: AgentInput, prepared: tuple[list[dict[str, Any]], str] | Exception
    ) -> PolicyOutput:
        if isinstance(prepared, Exception):
            raise prepared
        msgs, prompt = prepared
        res = await self.calls.chat(msgs, **self._params())
        meta = self._base_meta(inp, prompt, res)
        if res.error is not None:
            error = f"request failed: {res.error}"
            return PolicyOutput(step="", raw=None, meta=meta, error=error, infra=_infra(res))
        raw = res.content
        flow = RetryFlow(raw, inp.observation.object_words, retries=self.parse_retries)
        while flow.pending is not None:
            follow = [
                {"role": "system", "content": FOLLOW_UP_SYSTEM},
                {"role": "user", "content": flow.pending},
            ]
            r = await self.calls.chat(follow, **self._params(max_tokens=self.follow_up_tokens))
            meta["calls"].append(_call(r))
            if r.error is not None and r.infra:  # the step needed this answer: the server failed it
                meta["retries"] = [*flow.exchanges, {"kind": flow.parsed.retry, "http": r.meta()}]
                error = f"follow-up request failed: {r.error}"
                return PolicyOutput(step="", raw=raw, meta=meta, error=error, infra=True)
            flow.feed(r.content, error=None if r.error is None else f"request failed: {r.error}")
            flow.exchanges[-1].update(http=r.meta(), max_tokens=self.follow_up_tokens)
        meta.update(flow.meta())
        p = flow.parsed
        return PolicyOutput(step=p.step, raw=raw if raw is not None else "", meta=meta, error=p.error)

    async def _sample(
        self, inp: AgentInput, prepared: tuple[list[dict[str, Any]], str], k: int, temperature: float
    ) -> list[PolicyOutput]:
        msgs, prompt = prepared
        res = await self.calls.chat(msgs, **self._params(temperature, n=k if k > 1 else None))
        pairs: list[tuple[str | None, ChatResult]] = [] if res.error else [(c, res) for c in res.contents[:k]]
        if len(pairs) < k:
            # Servers that refuse or ignore n > 1: one request per missing candidate, concurrently, each
            # with its own seed (one seed for all would make seeded servers return k copies).
            extra = await asyncio.gather(
                *(
                    self.calls.chat(msgs, **self._params(temperature, offset=1 + j))
                    for j in range(k - len(pairs))
                )
            )
            pairs += [(r.content, r) for r in extra]
        outs = []
        counted: set[int] = set()
        for i, (content, r) in enumerate(pairs):
            meta = {**self._base_meta(inp, prompt, r), "sample_index": i, "temperature": temperature}
            if id(r) in counted:  # one request answered several candidates: its cost is counted once
                meta["calls"] = []
            counted.add(id(r))
            if r.error is not None:
                error = f"request failed: {r.error}"
                outs.append(PolicyOutput(step="", meta=meta, error=error, infra=_infra(r)))
                continue
            p = parse_response(content, inp.observation.object_words)
            meta.update({"action": p.action, "object": p.object, "reasoning": p.reasoning})
            outs.append(PolicyOutput(step=p.step, raw=content or "", meta=meta, error=p.error))
        return outs
