"""Round two's pre-registered decision rule, computed mechanically from per-episode outcomes.

The rule (docs/method.md, "Round two: the decision rule, fixed before any round-two number"): the
paper's claim **holds here** only if D²PO at its dev-picked learning rate beats **both** DPO and
SFT-continued at theirs on SR over seen ∪ unseen, i.e. both trial-clustered, seed-paired 95 % intervals
of the difference lie wholly above 0 (10,000 resamples, bootstrap seed 0). Otherwise it **does not hold
here**, and an interval wholly below 0 is named: D²PO is worse than that comparator. Nothing here is a
setting of the run: the rule is fixed, so the preset cannot change it.

Outcomes are the rows of ``outcomes.jsonl``: ``{"method", "lr", "seed", "split", "episode", "success",
"pl"}`` (success 0/1, PL in [0, 1] or null).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

RULE = (
    "holds here only if D²PO at its dev-picked lr beats both DPO and SFT-continued at theirs on SR over "
    "seen ∪ unseen: both trial-clustered, seed-paired 95 % intervals of D²PO − comparator wholly above 0; "
    "otherwise does not hold here (an interval wholly below 0: D²PO is worse than that comparator)"
)
METHOD = "d2po"
COMPARATORS = ("dpo", "sft-cont")
SPLITS = ("seen", "unseen")
RESAMPLES = 10_000
BOOT_SEED = 0
LABELS = {
    "S": "S",
    "dpo": "DPO",
    "d2po": "D²PO",
    "sft-cont": "SFT-continued",
    "d2po-norm": "D²PO (normalised state term)",
    "sft-chosen": "SFT on the chosen answers",
    "d2po-shared": "D²PO (shared-source pairs)",
}


def _interval_text(c: Mapping[str, Any]) -> str:
    return f"{c['diff']:+.2f} [{c['lo']:+.2f}, {c['hi']:+.2f}]"


def decide(intervals: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The verdict from the intervals of D²PO − comparator (``comparator -> {"diff", "lo", "hi"}``)."""
    missing = [c for c in COMPARATORS if c not in intervals]
    if missing:
        raise ValueError(
            f"the rule compares D²PO with {', '.join(COMPARATORS)}; missing: {', '.join(missing)}"
        )
    above = [c for c in COMPARATORS if intervals[c]["lo"] > 0]
    below = [c for c in COMPARATORS if intervals[c]["hi"] < 0]
    holds = len(above) == len(COMPARATORS)
    parts = [f"D²PO − {LABELS[c]} {_interval_text(intervals[c])}" for c in COMPARATORS]
    statement = (
        f"The paper's claim {'holds here' if holds else 'does not hold here'}: "
        + ", ".join(parts)
        + " SR points on seen ∪ unseen (trial-clustered, seed-paired 95 % intervals)"
    )
    if below:
        statement += (
            "; D²PO is worse than " + " and ".join(LABELS[c] for c in below) + " (interval wholly below 0)"
        )
    return {
        "verdict": "holds here" if holds else "does not hold here",
        "above_zero": above,
        "below_zero": below,
        "statement": statement + ".",
    }


def scores(
    outcomes: Iterable[Mapping[str, Any]], method: str, lr: float | None, splits: Sequence[str], metric: str
) -> tuple[dict[int, dict[str, float]], dict[str, str]]:
    """``seed -> episode -> score`` of one model over ``splits`` (``metric``: ``success`` or ``pl``;
    episodes without a value are left out), and ``episode -> split``."""
    out: dict[int, dict[str, float]] = {}
    where: dict[str, str] = {}
    for o in outcomes:
        if o["method"] != method or o["lr"] != lr or o["split"] not in splits or o[metric] is None:
            continue
        if where.setdefault(o["episode"], o["split"]) != o["split"]:
            raise ValueError(f"episode {o['episode']!r} is in two splits")
        out.setdefault(int(o["seed"]), {})[o["episode"]] = float(o[metric])
    return out, where


def interval(
    outcomes: Sequence[Mapping[str, Any]],
    a: tuple[str, float | None],
    b: tuple[str, float | None],
    splits: Sequence[str] = SPLITS,
    metric: str = "success",
    resamples: int = RESAMPLES,
    seed: int = BOOT_SEED,
) -> dict[str, Any]:
    """A − B (points) with its trial-clustered, seed-paired interval and the t-interval over seeds, on
    the episodes both models have a value for in every seed."""
    from votabench.scoring.compare import clustered_paired_interval

    sa, where = scores(outcomes, *a, splits, metric)
    sb, _ = scores(outcomes, *b, splits, metric)
    common = set.intersection(*(set(v) for v in (*sa.values(), *sb.values()))) if sa and sb else set()
    if not common:
        raise ValueError(f"no episodes scored by both {a} and {b} on {'/'.join(splits)}")
    pa = {s: {e: v[e] for e in common} for s, v in sa.items()}
    pb = {s: {e: v[e] for e in common} for s, v in sb.items()}
    res = clustered_paired_interval(
        pa, pb, resamples=resamples, seed=seed, splits={e: where[e] for e in common}
    )
    return {"a": a[0], "a_lr": a[1], "b": b[0], "b_lr": b[1], "splits": list(splits), "metric": metric, **res}


def verdict(
    outcomes: Sequence[Mapping[str, Any]], picks: Mapping[str, float], resamples: int = RESAMPLES
) -> dict[str, Any]:
    """The pre-registered verdict: D²PO at its picked lr against DPO and SFT-continued at theirs."""
    intervals = {
        c: interval(outcomes, (METHOD, picks[METHOD]), (c, picks[c]), SPLITS, "success", resamples, BOOT_SEED)
        for c in COMPARATORS
    }
    return {
        "computed": True,
        "rule": RULE,
        "resamples": resamples,
        "picks": {m: picks[m] for m in (METHOD, *COMPARATORS)},
        "intervals": intervals,
        **decide(intervals),
    }
