"""Consistency checks of a submission: counts match the splits, the overall row is the aggregate of the
types, values are in range, episode sequences name known episodes once each.

Every finding has a stable key ``<split>/<row>/<check>`` (e.g. ``unseen/Pick & Place/sr-granularity``).
Reproduced rows must pass exactly (up to float rounding). Published rows are kept verbatim, so a finding of
a *reported* row is accepted only when the file acknowledges that key in ``published_inconsistencies``
with a note; a stale acknowledgement (the check passes) is an error too, so the notes stay true.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from votabench.data.models import LABEL_ORDER
from votabench.leaderboard.submission import Score, Submission

# Episodes per split and type: the paper's task-type table, which the built data reproduces exactly
# (tests/leaderboard checks this against votabench.data.load_episodes).
SPLIT_TYPE_COUNTS: dict[str, dict[str, int]] = {
    "seen": dict(zip(LABEL_ORDER, (72, 84, 48, 112, 107, 126), strict=True)),
    "unseen": dict(zip(LABEL_ORDER, (141, 77, 70, 113, 136, 109), strict=True)),
}
OVERALL = "Overall"

EXACT = 1e-9  # reproduced rows: floats as computed
PUBLISHED = 0.005  # reported rows: the paper prints two decimals, so each value is off by at most this

# Checks a published row may fail and still be listed verbatim (with an acknowledgement).
ACKNOWLEDGEABLE = frozenset(
    {"sr-granularity", "sr-aggregate", "pl-aggregate", "pl-exceeds-sr", "sr-count", "success-sum"}
)


@dataclass(frozen=True)
class Finding:
    key: str  # "<split>/<row>/<check>"
    message: str

    @property
    def check(self) -> str:
        return self.key.rsplit("/", 1)[-1]


@dataclass
class Report:
    """The outcome of validating one submission."""

    origin: str
    errors: list[str] = field(default_factory=list)
    acknowledged: list[Finding] = field(default_factory=list)
    flags: list[str] = field(default_factory=list)  # not errors, but a reader must see them (partial rows)

    @property
    def ok(self) -> bool:
        return not self.errors


def _tol(sub: Submission) -> float:
    return PUBLISHED if sub.source == "reported" else EXACT


def _nearest_count(sr: float, n: int) -> int:
    return round(sr * n / 100.0)


def score_findings(sub: Submission) -> list[Finding]:
    """Findings about the numbers alone (no data needed)."""
    out: list[Finding] = []
    tol = _tol(sub)
    for split, result in sub.splits.items():
        sizes = SPLIT_TYPE_COUNTS[split]

        def add(row: str, check: str, msg: str, split: str = split) -> None:
            out.append(Finding(f"{split}/{row}/{check}", f"{split} {row}: {msg}"))

        rows: list[tuple[str, Score]] = [*result.by_type.items(), (OVERALL, result.overall)]
        for row, sc in rows:
            want_n = sizes[row] if row != OVERALL else sum(sizes.values())
            # A partial row may have fewer (episode_findings checks them against its sequences).
            if sc.n > want_n or (sc.n != want_n and not sub.partial):
                add(row, "count", f"n = {sc.n}, but the {split} split has {want_n} {row} episodes")
            if sc.n == 0:
                continue
            if sc.n_success is None:
                if sub.source == "reproduced":
                    add(row, "missing-count", "a reproduced row must give n_success")
                else:
                    k = _nearest_count(sc.sr, sc.n)
                    if abs(sc.sr - 100.0 * k / sc.n) > PUBLISHED + EXACT:
                        add(
                            row,
                            "sr-granularity",
                            f"SR {sc.sr:.2f} is not a whole number of successes out of {sc.n} "
                            f"(nearest: {k}/{sc.n} = {100.0 * k / sc.n:.2f})",
                        )
            elif abs(sc.sr - 100.0 * sc.n_success / sc.n) > tol + EXACT:
                add(
                    row,
                    "sr-count",
                    f"SR {sc.sr:.4f} != 100·{sc.n_success}/{sc.n} = {100.0 * sc.n_success / sc.n:.4f}",
                )
            # Per episode PL <= success, so PL <= SR; published values may each be rounded.
            if sc.pl > sc.sr + 2 * tol + EXACT:
                add(row, "pl-exceeds-sr", f"PL {sc.pl:.2f} exceeds SR {sc.sr:.2f}")

        types = list(result.by_type.values())
        total = sum(s.n for s in types)
        if sub.partial and result.overall.n != total:
            add(OVERALL, "count", f"n = {result.overall.n}, but the types hold {total} episodes")
        if result.overall.n == total and total > 0:
            # Aggregates over the types: each published type value may be off by PUBLISHED, and so may
            # the overall value, hence 2·tol.
            agg_sr = sum(s.n * s.sr for s in types) / total
            agg_pl = sum(s.n * s.pl for s in types) / total
            if abs(result.overall.sr - agg_sr) > 2 * tol + EXACT:
                add(
                    OVERALL,
                    "sr-aggregate",
                    f"SR {result.overall.sr:.4f} != {agg_sr:.4f}, the episode-weighted mean of the types",
                )
            if abs(result.overall.pl - agg_pl) > 2 * tol + EXACT:
                add(
                    OVERALL,
                    "pl-aggregate",
                    f"PL {result.overall.pl:.4f} != {agg_pl:.4f}, the episode-weighted mean of the types",
                )
            succ = [s.n_success for s in types]
            if result.overall.n_success is not None and all(x is not None for x in succ):
                summed = sum(x for x in succ if x is not None)
                if result.overall.n_success != summed:
                    add(
                        OVERALL,
                        "success-sum",
                        f"n_success {result.overall.n_success} != {summed}, the sum over the types",
                    )
    return out


def episode_findings(
    sub: Submission, split_episodes: Callable[[str], Mapping[str, str]] | None = None
) -> list[Finding]:
    """Findings about the per-episode sequences: duplicates, unknown ids, missing episodes and the
    recorded outcomes against the per-type success counts.

    ``split_episodes(split)`` maps each episode id of the split to its type label (default: the built
    data via :func:`votabench.data.load_episodes`).
    """
    out: list[Finding] = []
    for split, result in sub.splits.items():
        if not result.episodes:
            continue
        index = (split_episodes or _data_index)(split)
        counts = Counter(ep.id for ep in result.episodes)
        dup = sorted(i for i, c in counts.items() if c > 1)
        if dup:
            out.append(
                Finding(
                    f"{split}/episodes/duplicate",
                    f"{split}: {len(dup)} episode id(s) appear more than once: {_few(dup)}",
                )
            )
        unknown = sorted(i for i in counts if i not in index)
        if unknown:
            out.append(
                Finding(
                    f"{split}/episodes/unknown",
                    f"{split}: {len(unknown)} episode id(s) are not in the {split} split: {_few(unknown)}",
                )
            )
        missing = [i for i in index if i not in counts]
        if missing and not sub.partial:
            out.append(
                Finding(
                    f"{split}/episodes/missing",
                    f"{split}: {len(missing)} of {len(index)} episodes have no sequence: {_few(missing)}",
                )
            )
        if dup or unknown:
            continue
        if sub.partial:
            held = Counter(index[ep.id] for ep in result.episodes)
            for label, sc in result.by_type.items():
                if sc.n != held[label]:
                    out.append(
                        Finding(
                            f"{split}/{label}/count",
                            f"{split} {label}: n = {sc.n}, but the episode sequences hold {held[label]} "
                            f"{label} episodes",
                        )
                    )
        claimed = Counter(index[ep.id] for ep in result.episodes if ep.success)
        if all(ep.success is not None for ep in result.episodes):
            for label, sc in result.by_type.items():
                if sc.n_success is not None and claimed[label] != sc.n_success:
                    out.append(
                        Finding(
                            f"{split}/{label}/episode-outcomes",
                            f"{split} {label}: the episode sequences record {claimed[label]} successes, "
                            f"the scores say n_success = {sc.n_success}",
                        )
                    )
    return out


def _few(ids: list[str], k: int = 5) -> str:
    return ", ".join(ids[:k]) + (f", ... (+{len(ids) - k})" if len(ids) > k else "")


def _data_index(split: str) -> dict[str, str]:
    from votabench.data import load_episodes

    return {e.id: e.type_label for e in load_episodes(split)}


def validate(sub: Submission, origin: str = "<submission>", *, check_episodes: bool = True) -> Report:
    """Every finding of ``sub`` that is an error, and the published inconsistencies it acknowledges."""
    report = Report(origin)
    if sub.partial:
        short = {
            split: (r.overall.n, sum(SPLIT_TYPE_COUNTS[split].values())) for split, r in sub.splits.items()
        }
        report.flags += [
            f"partial: {split} covers {n} of {size} episodes"
            for split, (n, size) in short.items()
            if n < size
        ]
        if not report.flags:
            report.errors.append("partial is set, but every split covers all its episodes")
    findings = score_findings(sub)
    if check_episodes:
        findings += episode_findings(sub)
    acks = {a.key: a for a in sub.published_inconsistencies}
    dup_acks = [k for k, c in Counter(a.key for a in sub.published_inconsistencies).items() if c > 1]
    for k in dup_acks:
        report.errors.append(f"published_inconsistencies lists {k!r} more than once")
    seen_keys = set()
    for f in findings:
        seen_keys.add(f.key)
        if sub.source == "reported" and f.key in acks and f.check in ACKNOWLEDGEABLE:
            report.acknowledged.append(f)
        else:
            report.errors.append(f.message + f"  [{f.key}]")
    for key in acks:
        if key not in seen_keys:
            report.errors.append(
                f"published_inconsistencies lists {key!r}, but that check passes (stale note)"
            )
    return report
