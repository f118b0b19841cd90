"""What one model call cost, as a policy records it in a step's ``policy_meta["calls"]``.

One entry per call made for the step (the first answer and each remap/regen follow-up):
``prompt_tokens`` and ``completion_tokens`` (a server's ``usage``, or the tokenizer's counts for local
models; None when unknown), ``latency_s`` (the call's wall time; a cache hit's is the lookup's) and,
when a cache of model calls is in use (:mod:`votabench.policies.cache`), ``cached``.
:mod:`votabench.scoring.usage` sums them for ``summary.json``, ``report`` and ``compare``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def _count(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 0 else None


def call_entry(
    prompt_tokens: Any, completion_tokens: Any, latency_s: float, cached: bool | None = None
) -> dict[str, Any]:
    """One entry of ``policy_meta["calls"]`` (token counts that are not counts become None)."""
    out: dict[str, Any] = {
        "prompt_tokens": _count(prompt_tokens),
        "completion_tokens": _count(completion_tokens),
        "latency_s": round(float(latency_s), 4),
    }
    if cached is not None:
        out["cached"] = bool(cached)
    return out


def from_usage(usage: Any, latency_s: float, cached: bool | None = None) -> dict[str, Any]:
    """The entry of a chat-completions answer: its ``usage`` object (``prompt_tokens``,
    ``completion_tokens``) as the server reported it."""
    u = usage if isinstance(usage, Mapping) else {}
    return call_entry(u.get("prompt_tokens"), u.get("completion_tokens"), latency_s, cached)
