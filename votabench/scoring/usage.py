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


def accounting(records: Iterable[EpisodeRecord | Mapping[str, Any]]) -> dict[str, Any]:
    """A summary's ``usage`` and ``cache`` entries, where the records have any (else neither)."""
    recs = _latest(records)
    found = {"usage": usage_summary(recs), "cache": cache_counts(recs)}
    return {k: v for k, v in found.items() if v is not None}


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
    ]
    if lat.get("n"):
        lines.append(
            f"latency of {num(lat.get('n'))} calls to the model: p50 {num(lat.get('p50'), '.3f')} s, "
            f"p95 {num(lat.get('p95'), '.3f')} s, mean {num(lat.get('mean'), '.3f')} s"
        )
    else:
        lines.append("no call went to the model (every answer came from the cache)")
    if usage.get("n_calls_without_usage"):
        lines.append(f"{num(usage['n_calls_without_usage'])} calls without token counts")
    return lines


def _cell(v: Any, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def usage_markdown(usage: Mapping[str, Any] | None, cache: Mapping[str, int] | None = None) -> list[str]:
    """The report's "Cost" section: calls and tokens in all, per episode and per step, the latency of the
    calls to the model, the cache's hits and misses. No lines for a run without model calls."""
    if not usage:
        return []
    ep, st, lat = usage.get("per_episode") or {}, usage.get("per_step") or {}, usage.get("latency_s") or {}
    lines = ["## Cost", "", "| | total | per episode | per step |", "|:---|---:|---:|---:|"]
    for key, name in (("calls", "model calls"), ("prompt_tokens", "prompt tokens"),
                      ("completion_tokens", "completion tokens"), ("total_tokens", "tokens")):  # fmt: skip
        total = usage.get("n_calls" if key == "calls" else key)
        lines.append(
            f"| {name} | {_cell(total, ',')} | {_cell(ep.get(key), ',.2f')} | {_cell(st.get(key), ',.2f')} |"
        )
    lines += [
        "",
        f"Latency of the {_cell(lat.get('n'), ',')} calls that went to the model: p50 "
        f"{_cell(lat.get('p50'), '.3f')} s, p95 {_cell(lat.get('p95'), '.3f')} s, mean "
        f"{_cell(lat.get('mean'), '.3f')} s.",
    ]
    if usage.get("n_calls_without_usage"):
        lines.append(f"{usage['n_calls_without_usage']} calls came without token counts (counted as 0).")
    if cache:
        lines.append(
            f"Cache of model calls: {cache['hits']} hits, {cache['misses']} misses "
            f"({usage.get('cached_tokens', 0):,} of the tokens were answered from it)."
        )
    return [*lines, ""]


def compare_usage(groups: Sequence[Any]) -> list[dict[str, Any]]:
    """Per run of each compared group (``votabench.scoring.compare.Group``), the accounting of the episodes
    every run shares (those ``compare`` compares); runs without model calls have ``usage`` None."""
    all_runs = [recs for g in groups for recs in g.records]
    shared = [eid for eid in all_runs[0] if all(eid in r for r in all_runs[1:])] if all_runs else []
    rows = []
    for g in groups:
        for d, recs in zip(g.dirs, g.records, strict=True):
            rows.append({"group": g.name, "run": str(d), "usage": usage_summary([recs[e] for e in shared])})
    return rows


def compare_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The cost of each compared run, one row each (empty when no run made model calls)."""
    if not any(r.get("usage") for r in rows):
        return ""
    several = len({r["group"] for r in rows}) < len(rows)
    head = "| run | calls | tokens | tokens / episode | tokens / step | p50 latency s | p95 latency s |"
    lines = ["", "**Cost** (the shared episodes)", "", head, "|:---|" + "---:|" * 6]
    for r in rows:
        u = r.get("usage") or {}
        lat, ep, st = u.get("latency_s") or {}, u.get("per_episode") or {}, u.get("per_step") or {}
        name = f"{r['group']} ({r['run']})" if several else str(r["group"])
        cells = [
            name,
            _cell(u.get("n_calls"), ","),
            _cell(u.get("total_tokens"), ","),
            _cell(ep.get("total_tokens"), ",.1f"),
            _cell(st.get("total_tokens"), ",.1f"),
            _cell(lat.get("p50"), ".3f"),
            _cell(lat.get("p95"), ".3f"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
