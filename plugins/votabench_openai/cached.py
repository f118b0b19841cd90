"""The ``openai`` policy's and judge's calls through the cache of model calls
(:mod:`votabench.policies.cache`).

The key of a chat-completions call is the model as the server serves it (the name sent, and the
``root`` checkpoint its ``/models`` lists, when the preflight read it), the base URL's identity (no
user-info, query values as digests: :func:`votabench.runs.redact.url_identity`), the messages (inline
images by content hash), every request parameter (temperature, max_tokens, seed, n, ``extra_body``),
and for a sampled call (temperature above 0) the index of the draw. Only successful answers are stored
(their choices' texts and the scrubbed response body: id, model, usage); a failed request is asked
again next time. The API key is never part of a key or a value.
"""

from __future__ import annotations

import time
from typing import Any

from votabench.policies.cache import CallCache, Draws, request_key
from votabench_openai.client import ChatClient, ChatResult, OpenAIConfigError

KIND = "openai-chat"


class CachedChat:
    """``chat(messages, **params)`` as :meth:`ChatClient.chat`, answered from ``cache`` when it can be."""

    def __init__(self, client: ChatClient, cache: CallCache | None) -> None:
        self.client = client
        self.cache = cache
        self.draws = Draws()

    def identity(self, model: str) -> dict[str, Any]:
        """The model a call goes to (:meth:`ChatClient.resolved`: its ``/models`` root, the base URL's
        identity); ``model`` is the name the call sends."""
        resolved = self.client.resolved()
        root = (resolved.get("model_listing") or {}).get("root")
        return {"model": model, "root": root, "base_url": resolved["base_url"]}

    async def chat(self, messages: list[dict[str, Any]], **params: Any) -> ChatResult:
        cache = self.cache
        if cache is None:
            return await self.client.chat(messages, **params)
        try:
            model = await self.client.resolve_model()
        except OpenAIConfigError:
            return await self.client.chat(messages, **params)  # it reports the error as a result
        t0 = time.perf_counter()
        identity = self.identity(model)
        key = request_key(KIND, identity, messages, params)
        if float(params.get("temperature") or 0.0) > 0.0:  # sampled: the n-th identical request's draw
            key = request_key(KIND, identity, messages, {**params, "draw": self.draws.next(key)})
        stored = cache.get(key)
        if stored is not None and isinstance(stored.get("contents"), list):
            return ChatResult(
                contents=[c if isinstance(c, str) or c is None else str(c) for c in stored["contents"]],
                response=stored.get("response") if isinstance(stored.get("response"), dict) else None,
                latency_s=time.perf_counter() - t0,
                cached=True,
            )
        res = await self.client.chat(messages, **params)
        if res.error is None and res.contents:
            shown = f"{model} @ {identity['base_url']}"
            value = {"contents": res.contents, "response": res.response, "latency_s": res.latency_s}
            cache.put(key, value, kind=KIND, model=shown)
        res.cached = False
        return res

    def close(self) -> None:
        if self.cache is not None:
            self.cache.close()
