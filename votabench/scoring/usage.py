"""Token and latency accounting, and the cache's hit and miss counts, over a run's records.

Every model call a policy made for a step is an entry of that step's ``policy_meta["calls"]``
(:mod:`votabench.policies.calls`). :func:`usage_summary` sums them over the episodes (the last record of
an id wins): prompt, completion and total tokens, in all and per episode and per planner output, and
the latency of the calls that went to the model (mean, p50, p95; cache hits are counted apart, their
latency being a lookup's). Tokens are the answers' as the server or tokenizer counted them, cached ones
included (``cached_tokens`` says how many of them this run did not pay for). :func:`cache_counts` gives
the hits and misses of a run that used the cache of model calls.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

from votabench.runs.records import EpisodeRecord


def _latest(records: Iterable[EpisodeRecord | Mapping[str, Any]]) -> list[EpisodeRecord]:
    from votabench.scoring.metrics import dedupe

    return dedupe(records)[0]


def calls_of(record: EpisodeRecord) -> Iterator[Mapping[str, Any]]:
    """The model calls recorded for the steps of ``record``."""
    for step in record.steps:
        calls = step.policy_meta.get("calls")
        if isinstance(calls, list):
            yield from (c for c in calls if isinstance(c, Mapping))


def _int(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def percentile(values: Sequence[float], q: float) -> float | None:
    """The ``q``-th percentile (0-100) of ``values``, interpolated linearly between closest ranks."""
    if not values:
        return None
    xs = sorted(values)
    pos = (len(xs) - 1) * q / 100.0
    lo, hi = math.floor(pos), math.ceil(pos)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def _mean(total: float, n: int) -> float | None:
    return None if n == 0 else total / n


def _r(value: float | None, digits: int = 4) -> float | None:
    return None if value is None else round(value, digits)


def usage_summary(records: Iterable[EpisodeRecord | Mapping[str, Any]]) -> dict[str, Any] | None:
    """The run's token and latency accounting; None when no record has a model call in it."""
    recs = _latest(records)
    n_calls = n_cached = n_unknown = 0
    prompt = completion = cached_prompt = cached_completion = 0
    latencies: list[float] = []
    for r in recs:
        for c in calls_of(r):
            n_calls += 1
            p, k = _int(c.get("prompt_tokens")), _int(c.get("completion_tokens"))
            if p is None and k is None:
                n_unknown += 1
            prompt += p or 0
            completion += k or 0
            if c.get("cached") is True:
                n_cached += 1
                cached_prompt += p or 0
                cached_completion += k or 0
            elif isinstance(c.get("latency_s"), (int, float)):
                latencies.append(float(c["latency_s"]))
    if n_calls == 0:
        return None
    n_eps = len(recs)
    n_steps = sum(len(r.steps) for r in recs)
    total = prompt + completion

    def means(n: int) -> dict[str, float | None]:
        return {
            "calls": _r(_mean(n_calls, n)),
            "prompt_tokens": _r(_mean(prompt, n), 2),
            "completion_tokens": _r(_mean(completion, n), 2),
            "total_tokens": _r(_mean(total, n), 2),
        }

    return {
        "n_calls": n_calls,
        "n_calls_without_usage": n_unknown,
        "prompt_tokens": prompt,
        "completion_tokens": completion,
        "total_tokens": total,
        "cached_tokens": cached_prompt + cached_completion,
        "per_episode": means(n_eps),
        "per_step": means(n_steps),
        "latency_s": {
            "n": len(latencies),
            "total": _r(sum(latencies)),
            "mean": _r(_mean(sum(latencies), len(latencies))),
            "p50": _r(percentile(latencies, 50)),
            "p95": _r(percentile(latencies, 95)),
        },
        "n_cached_calls": n_cached,
    }


def cache_counts(records: Iterable[EpisodeRecord | Mapping[str, Any]]) -> dict[str, int] | None:
    """Calls answered from the cache of model calls (``hits``) and sent to the model (``misses``); None
    when no call was made with a cache in use. Also ``cached_outputs``: planner outputs whose every
    call came from the cache."""
    hits = misses = outputs = 0
    for r in _latest(records):
        for step in r.steps:
            calls = step.policy_meta.get("calls")
            if not isinstance(calls, list):
                continue
            marks = [c.get("cached") for c in calls if isinstance(c, Mapping) and "cached" in c]
            hits += sum(m is True for m in marks)
            misses += sum(m is False for m in marks)
            outputs += bool(marks) and all(m is True for m in marks)
    if hits == misses == 0:
        return None
    return {"hits": hits, "misses": misses, "cached_outputs": outputs}


def usage_lines(usage: Mapping[str, Any] | None) -> list[str]:
    """The accounting in a few lines of text (``report``, ``eval``)."""
    if not usage:
        return []
    lat = usage.get("latency_s") or {}
    ep, st = usage.get("per_episode") or {}, usage.get("per_step") or {}

    def num(v: Any, fmt: str = ",.0f") -> str:
        return "-" if v is None else format(v, fmt)

    lines = [
        f"{num(usage.get('n_calls'))} model calls, {num(usage.get('total_tokens'))} tokens "
        f"({num(usage.get('prompt_tokens'))} prompt, {num(usage.get('completion_tokens'))} completion)",
        f"per episode {num(ep.get('total_tokens'), ',.1f')} tokens, per step "
        f"{num(st.get('total_tokens'), ',.1f')} tokens",
        f"latency of {num(lat.get('n'))} calls to the model: p50 {num(lat.get('p50'), '.3f')} s, "
        f"p95 {num(lat.get('p95'), '.3f')} s, mean {num(lat.get('mean'), '.3f')} s",
    ]
    if usage.get("n_cached_calls"):
        lines.append(
            f"{num(usage['n_cached_calls'])} calls answered from the cache "
            f"({num(usage.get('cached_tokens'))} of the tokens)"
        )
    if usage.get("n_calls_without_usage"):
        lines.append(f"{num(usage['n_calls_without_usage'])} calls without token counts")
    return lines
