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

from collections.abc import Mapping, Sequence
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


def interval(
    outcomes: Sequence[Mapping[str, Any]],
    a: tuple[str, float | None],
    b: tuple[str, float | None],
    splits: Sequence[str] = SPLITS,
    metric: str = "success",
    resamples: int = RESAMPLES,
    seed: int = BOOT_SEED,
) -> dict[str, Any]:
    """A − B (points) with its trial-clustered, seed-paired interval and the t-interval over seeds: the
    one computation of :func:`stats.clustered_comparison` (what ``recompute_intervals.py`` prints), in
    the verdict's shape (method names and learning rates apart, ``success`` or ``pl``)."""
    import stats

    res = stats.clustered_comparison(
        outcomes, a, b, list(splits), "sr" if metric == "success" else metric, resamples, seed
    )
    keep = {k: v for k, v in res.items() if k not in ("a", "b", "split", "metric")}
    named = {"a": a[0], "a_lr": a[1], "b": b[0], "b_lr": b[1], "splits": list(splits), "metric": metric}
    return {**named, **keep}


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
