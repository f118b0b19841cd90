"""Honest comparisons of runs: paired bootstrap intervals, McNemar's exact test and Wilson intervals.

Every run directory holds every episode, so two runs on the same episodes can be compared *paired*:
each episode is its own control. ``votabench compare`` (docs/metrics.md, "Comparing runs") uses:

* **the paired bootstrap** for the difference of SR, PL, GC or PLW-GC between single runs: resample
  the shared episodes with replacement (the same episodes for every run), recompute each run's mean,
  take the difference; the 95% interval is the 2.5 and 97.5 percentiles of 10,000 such differences
  (seeded: same inputs, same interval). A difference that is the same on every episode (two identical
  runs) gives a zero-width interval: no resample can change it;
* **the trial-clustered, seed-paired bootstrap** for several seeds of one method (``--group``,
  :func:`clustered_paired_interval`): the episodes of one trial (``<trial>#k``: one scene and goal, other
  wordings) succeed or fail together, so a resample draws *trials* with replacement (within each split)
  and takes all their episodes; seed s of A is compared with seed s of B on the drawn episodes, and the
  statistic is the mean over seeds of those differences. Seeds are held, not resampled (three seeds
  have only ten distinct resamples): their spread is reported beside it as a **Student-t interval** of
  the per-seed differences (df = seeds - 1), from :func:`t_quantile` (the math module, no scipy). SR,
  PL, GC and PLW-GC each get it;
* **McNemar's exact test** for SR between two single runs: under "no difference", each episode that one
  run solves and the other does not (a discordant pair) is equally likely to go either way, so the
  smaller count is binomial(discordant, 1/2); the two-sided p is twice its tail, at most 1. It needs only
  integers (no scipy);
* **the Wilson interval** for one run's SR (``votabench report``, the leaderboard): the score interval of
  a binomial proportion, which stays inside [0, 100] and is honest near 0 and 100, where the normal
  approximation is not.

GC and PLW-GC are compared on the episodes that every run counted goal conditions for (``n_gc``; runs
of a votabench before those counts have none, and then GC is left out). Between single runs their
resamples are drawn after SR's and PL's from the row's stream, and with seeds each cell has its own
stream: SR's and PL's intervals are the same as without GC.

numpy is imported inside the bootstrap functions only: the report and the leaderboard need Wilson alone.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from statistics import NormalDist
from typing import TYPE_CHECKING, Any

from votabench.data.models import LABEL_ORDER
from votabench.errors import VotabenchError
from votabench.runs.records import EpisodeRecord, RunManifest
from votabench.scoring import metrics
from votabench.wording import opt

if TYPE_CHECKING:
    import numpy as np

LEVEL = 0.95
RESAMPLES = 10_000
_CHUNK = 1000  # resamples drawn at once: bounds memory (chunk x episodes indices), fixes the draw order
# Fields two runs must share to be compared (the refusal names the first that differs).
CHECKED_FIELDS = ("split", "seed", "rules", "backend")
_FIELD_WORDS = {"seed": "layout seed"}


class CompareError(VotabenchError):
    """Runs that cannot be compared (different settings, no shared episodes, bad --group)."""


# ------------------------------------------------------------------------------------------ single run
def wilson(k: int, n: int, level: float = LEVEL) -> tuple[float, float] | None:
    """The Wilson score interval of ``k`` successes in ``n`` trials, in percent; None when ``n == 0``."""
    if n <= 0:
        return None
    z = NormalDist().inv_cdf(0.5 + level / 2)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At k = 0 (k = n) the bound is exactly 0 (100); the formula leaves a rounding residue there.
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return 100 * lo, 100 * hi


def successes(sr: float, n: int, n_success: int | None = None) -> int:
    """The success count behind an SR: ``n_success`` when given, else ``round(SR · n / 100)`` (published
    rows print SR with two decimals, which pins the count for any n below 10,000)."""
    return int(n_success) if n_success is not None else round(sr * n / 100)


def intervals_overlap(a: tuple[float, float] | None, b: tuple[float, float] | None) -> bool:
    return a is not None and b is not None and a[0] <= b[1] and b[0] <= a[1]


def overlaps_above(scores: Sequence[tuple[float, int, int | None]], level: float = LEVEL) -> list[bool]:
    """For rows ranked by SR, given as ``(sr, n, n_success)``: whether each row's Wilson interval overlaps
    the row above's (False for the first row). The leaderboard marks those rows with "≈"."""
    cis = [wilson(successes(sr, n, k), n, level) for sr, n, k in scores]
    return [i > 0 and intervals_overlap(cis[i - 1], cis[i]) for i in range(len(cis))]


def _num(v: float | None, signed: bool = False) -> str:
    """Two decimals; ``signed`` adds the sign of a difference (none on zero, and never ``-0.00``)."""
    if v is None:
        return "–"
    v = v if v != 0 else 0.0
    return f"{v:+.2f}" if signed and v else f"{v:.2f}"


def _fmt_interval(ci: tuple[float, float] | None, signed: bool = False) -> str:
    if ci is None:
        return "–"
    return "[" + _num(ci[0], signed) + ", " + _num(ci[1], signed) + "]"


def _summary_rows(summary: Mapping[str, Any]) -> list[tuple[str, Mapping[str, Any]]]:
    by_type = summary.get("by_type") or {}
    rows = [(lab, by_type.get(lab) or {}) for lab in LABEL_ORDER]
    overall = {"n": summary.get("n_episodes", 0), "n_success": summary.get("n_success", 0)}
    return [*rows, (metrics.OVERALL, overall)]


def wilson_markdown(summary: Mapping[str, Any], level: float = LEVEL) -> str:
    """A one-row markdown table: each type's SR with its Wilson interval (the report's Results)."""
    cells = []
    for _, row in _summary_rows(summary):
        n, k = int(row.get("n") or 0), int(row.get("n_success") or 0)
        cells.append("–" if n == 0 else f"{100 * k / n:.2f} {_fmt_interval(wilson(k, n, level))}")
    labels = [metrics.paper_label(lab) for lab, _ in _summary_rows(summary)]
    pct = f"{100 * level:g}%"
    return (
        "| | " + " | ".join(labels) + " |\n|:---|" + "---:|" * len(labels) + "\n"
        f"| SR [{pct} interval, Wilson] | " + " | ".join(cells) + " |\n"
    )


def wilson_line(summary: Mapping[str, Any], level: float = LEVEL) -> str:
    """The same as one line of text, for the console."""
    parts = []
    for label, row in _summary_rows(summary):
        n, k = int(row.get("n") or 0), int(row.get("n_success") or 0)
        if n:
            lo, hi = wilson(k, n, level) or (0.0, 0.0)
            parts.append(f"{metrics.paper_label(label)} {100 * k / n:.1f} [{lo:.1f}, {hi:.1f}]")
    return f"SR with {100 * level:g}% Wilson intervals: " + " · ".join(parts)


# -------------------------------------------------------------------------------------------- tests
def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p for ``b`` and ``c`` discordant pairs: ``min(1, 2·P(X <= min(b, c)))``
    with X ~ Binomial(b + c, 1/2). Exact integer arithmetic; 1.0 when there is no discordant pair."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1))
    return min(1.0, 2 * tail / (1 << n))  # 1 << n, not 2**n: an int to the type checker, same value


def percentile_interval(samples: np.ndarray, level: float = LEVEL) -> tuple[float, float]:
    import numpy as np

    lo, hi = np.quantile(samples, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def bootstrap_means(groups: Sequence[np.ndarray], resamples: int, rng: np.random.Generator) -> np.ndarray:
    """Resampled means of each group, shape ``(resamples, len(groups))``.

    Each group is a 1-D array of one run's values over the same episodes (same positions in every
    group). Per resample: one draw of the episodes with replacement, shared by all groups (paired).
    """
    import numpy as np

    n_e = len(groups[0])
    out = np.empty((resamples, len(groups)))
    for start in range(0, resamples, _CHUNK):
        c = min(_CHUNK, resamples - start)
        idx_e = rng.integers(0, n_e, size=(c, n_e))
        for g, y in enumerate(groups):
            out[start : start + c, g] = y[idx_e].mean(axis=1)
    return out


def paired_bootstrap_interval(
    a: Sequence[float], b: Sequence[float], resamples: int = RESAMPLES, seed: int = 0, level: float = LEVEL
) -> tuple[float, float]:
    """The paired bootstrap interval of ``mean(b) - mean(a)`` (in the data's units) over paired values."""
    import numpy as np

    ya, yb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if ya.shape != yb.shape or ya.ndim != 1 or len(ya) == 0:
        raise ValueError("a and b must be non-empty and of the same length")
    means = bootstrap_means([ya, yb], resamples, np.random.default_rng(seed))
    return percentile_interval(means[:, 1] - means[:, 0], level)


# ------------------------------------------------------------------- seeds: t and the clustered bootstrap
def _t_within(t: float, df: int) -> float:
    """P(|T| <= t) for Student's t with an integer ``df``: the finite sums of Abramowitz & Stegun
    26.7.3 (odd df) and 26.7.4 (even df) in theta = atan(t / sqrt(df))."""
    theta = math.atan(t / math.sqrt(df))
    c2 = math.cos(theta) ** 2
    term = total = 1.0
    if df % 2 == 0:  # sin(theta) * (1 + 1/2 cos^2 + 1·3/(2·4) cos^4 + ... up to cos^(df-2))
        for k in range(1, df // 2):
            term *= c2 * (2 * k - 1) / (2 * k)
            total += term
        return math.sin(theta) * total
    if df == 1:
        return 2 * theta / math.pi
    for k in range(1, (df - 1) // 2):  # 1 + 2/3 cos^2 + 2·4/(3·5) cos^4 + ... up to cos^(df-3)
        term *= c2 * (2 * k) / (2 * k + 1)
        total += term
    return 2 / math.pi * (theta + math.sin(theta) * math.cos(theta) * total)


def t_quantile(df: int, level: float = LEVEL) -> float:
    """The two-sided Student-t critical value: ``t`` with ``P(|T| <= t) = level`` at ``df`` degrees of
    freedom (4.3027 for df 2 at 95%), by bisection on the exact distribution function."""
    if df < 1 or not 0 < level < 1:
        raise ValueError(f"t_quantile needs df >= 1 and 0 < level < 1 (got df {df}, level {level})")
    lo, hi = 0.0, 1.0
    while _t_within(hi, df) < level:
        lo, hi = hi, 2 * hi
    for _ in range(200):
        mid = (lo + hi) / 2
        if mid in (lo, hi):  # the float grid is exhausted
            break
        lo, hi = (mid, hi) if _t_within(mid, df) < level else (lo, mid)
    return (lo + hi) / 2


def t_interval(values: Sequence[float], level: float = LEVEL) -> tuple[float, float] | None:
    """The Student-t interval of the mean of ``values`` (one per seed): mean ± t(n - 1) · sd / sqrt(n),
    sd with ddof 1; None for fewer than two values."""
    n = len(values)
    if n < 2:
        return None
    mean = math.fsum(values) / n
    sd = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1))
    half = t_quantile(n - 1, level) * sd / math.sqrt(n)
    return mean - half, mean + half


def trial_of(episode_id: str) -> str:
    """The trial an episode belongs to: its id up to ``#`` (ids are ``<trial_id>#<repeat_idx>``; all
    annotations of one trial share the scene and the goal). An id without ``#`` is its own trial."""
    return episode_id.partition("#")[0]


def clustered_means(
    values: np.ndarray,
    episode_ids: Sequence[str],
    resamples: int,
    rng: np.random.Generator,
    splits: Mapping[str, str] | None = None,
) -> np.ndarray:
    """Resampled means of per-episode ``values`` (1-D, aligned with ``episode_ids``), shape
    ``(resamples,)``: per resample, within each split (``splits``: episode id -> split; one split when
    None) as many trials as it has, drawn with replacement, each bringing all its episodes; the value is
    the mean over the drawn episodes (trials of several sizes: their episodes weigh alike)."""
    import numpy as np

    where: dict[tuple[str, str], int] = {}  # (split, trial) -> its index
    for e in episode_ids:
        where.setdefault(((splits or {}).get(e, ""), trial_of(e)), len(where))
    trial = np.array([where[((splits or {}).get(e, ""), trial_of(e))] for e in episode_ids])
    sums = np.bincount(trial, weights=np.asarray(values, dtype=float), minlength=len(where))
    sizes = np.bincount(trial, minlength=len(where)).astype(float)
    strata: dict[str, list[int]] = {}
    for (split, _), t in where.items():
        strata.setdefault(split, []).append(t)
    members = [np.array(ts) for ts in strata.values()]
    out = np.empty(resamples)
    for start in range(0, resamples, _CHUNK):
        c = min(_CHUNK, resamples - start)
        num, den = np.zeros(c), np.zeros(c)
        for ts in members:
            drawn = ts[rng.integers(0, len(ts), size=(c, len(ts)))]
            num += sums[drawn].sum(axis=1)
            den += sizes[drawn].sum(axis=1)
        out[start : start + c] = num / den
    return out


def _seed_paired(
    values: Mapping[int, np.ndarray],
    episode_ids: Sequence[str],
    resamples: int,
    rng: np.random.Generator,
    level: float,
    splits: Mapping[str, str] | None,
) -> dict[str, Any]:
    """The statistic over seeds of per-seed, per-episode ``values`` (fractions): point value, per-seed
    values, the trial-clustered interval (seeds held) and the t-interval over seeds, all ×100."""
    import numpy as np

    per_seed = {s: 100 * float(v.mean()) for s, v in values.items()}
    by_episode = np.mean(np.stack(list(values.values())), axis=0)  # the same draw for every seed: paired
    boot = 100 * clustered_means(by_episode, episode_ids, resamples, rng, splits)
    lo, hi = percentile_interval(boot, level)
    t = t_interval(list(per_seed.values()), level)
    n_trials = len({((splits or {}).get(e, ""), trial_of(e)) for e in episode_ids})
    return {
        "diff": math.fsum(per_seed.values()) / len(per_seed),
        "lo": lo,
        "hi": hi,
        "per_seed": per_seed,
        "t_lo": None if t is None else t[0],
        "t_hi": None if t is None else t[1],
        "n_trials": n_trials,
        "n_episodes": len(episode_ids),
    }


def clustered_paired_interval(
    a: Mapping[int, Mapping[str, float]],
    b: Mapping[int, Mapping[str, float]],
    *,
    resamples: int = RESAMPLES,
    seed: int = 0,
    level: float = LEVEL,
    splits: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The difference A − B in percentage points, its trial-clustered, seed-paired bootstrap interval and
    the Student-t interval of its per-seed values.

    ``a`` and ``b`` map a seed to ``episode id -> score`` (0/1 for SR, PL in [0, 1]); both need the same
    seeds and every seed the same episodes. The statistic is the mean over seeds of (mean of A's seed s
    − mean of B's seed s) over the episodes; a resample draws trials (:func:`trial_of`) with replacement
    within each split (``splits``: episode id -> split, for a union of splits; one split when None),
    each with all its episodes, and recomputes it with seeds held paired. Returns ``{"diff", "lo",
    "hi", "per_seed": {seed: diff}, "t_lo", "t_hi" (None with one seed), "n_trials", "n_episodes"}``.
    """
    import numpy as np

    if resamples < 1:
        raise CompareError("resamples must be at least 1")
    if set(a) != set(b):
        only = sorted(set(a) ^ set(b))
        raise CompareError(
            f"seeds are paired, but seed(s) {only} are in only one of the two "
            f"(A: {sorted(a)}, B: {sorted(b)})"
        )
    if not a:
        raise CompareError("no seeds to compare")
    seeds = sorted(a)
    ids = sorted(a[seeds[0]])
    if not ids:
        raise CompareError(f"seed {seeds[0]} of A scores no episode")
    for name, side in (("A", a), ("B", b)):
        for s in seeds:
            if set(side[s]) != set(ids):
                n_diff = len(set(side[s]) ^ set(ids))
                raise CompareError(
                    f"seed {s} of {name} differs from seed {seeds[0]} of A in {n_diff} episode(s); "
                    "every seed of both must score the same episodes"
                )
    try:
        diffs = {
            s: np.array([a[s][e] for e in ids], float) - np.array([b[s][e] for e in ids], float)
            for s in seeds
        }
    except (TypeError, ValueError):
        diffs = {}
    if not diffs or not all(np.isfinite(d).all() for d in diffs.values()):
        raise CompareError("scores must be finite numbers (leave out the episodes without a PL)")
    if splits is not None and (missing := [e for e in ids if e not in splits]):
        raise CompareError(f"splits names no split for {len(missing)} episode(s), e.g. {missing[0]!r}")
    return _seed_paired(diffs, ids, resamples, np.random.default_rng(seed), level, splits)


# ------------------------------------------------------------------------------------------ loading
@dataclass
class Group:
    """One method: one run, or several seeds of it (``--group NAME=DIR,DIR``)."""

    name: str
    dirs: list[Path]
    manifests: list[RunManifest]
    records: list[dict[str, EpisodeRecord]]  # per run: episode id -> record
    warnings: list[str] = field(default_factory=list)

    @property
    def seeds(self) -> list[int]:
        """The distinct layout seeds of the group's runs."""
        return sorted({m.seed for m in self.manifests})


def load_group(name: str, dirs: Sequence[Path]) -> Group:
    from votabench.runs.rundir import read_run

    manifests, records, warnings = [], [], []
    for d in dirs:
        manifest, recs, problems = read_run(Path(d))
        assert manifest is not None  # read_run requires one by default
        manifests.append(manifest)
        records.append({r.episode_id: r for r in recs})
        warnings += [f"{d}: {p}" for p in problems]
    return Group(name, [Path(d) for d in dirs], manifests, records, warnings)


def parse_group(spec: str) -> tuple[str, list[Path]]:
    name, sep, dirs = spec.partition("=")
    paths = [Path(p) for p in dirs.split(",") if p.strip()]
    if not sep or not name.strip() or not paths:
        raise CompareError(f"{opt('--group', 'a group')} expects NAME=DIR,DIR,... (got {spec!r})")
    return name.strip(), paths


def name_runs(dirs: Sequence[Path]) -> list[str]:
    """Row names of single runs: the policy, else the directory name where two runs share a policy."""
    from votabench.runs.rundir import read_manifest

    policies = []
    for d in dirs:
        m = read_manifest(Path(d))
        policies.append(m.policy if m is not None else Path(d).name)
    names = [p if policies.count(p) == 1 else Path(d).name for p, d in zip(policies, dirs, strict=True)]
    return [n if names.count(n) == 1 else str(d) for n, d in zip(names, dirs, strict=True)]


def check_comparable(groups: Sequence[Group], force: bool = False) -> list[str]:
    """Refuse (one line naming the field) runs whose split, layout seed, rules or backend differ; with
    ``force``, return that line as a warning instead. Within a ``--group`` the layout seeds may differ;
    between groups their sets must match."""
    runs = [(d, m) for g in groups for d, m in zip(g.dirs, g.manifests, strict=True)]
    several_seeds = any(len(g.dirs) > 1 for g in groups)
    warnings = []
    for f in CHECKED_FIELDS:
        word = _FIELD_WORDS.get(f, f)
        if f == "seed" and several_seeds:
            sets = {g.name: g.seeds for g in groups}
            if len({tuple(s) for s in sets.values()}) > 1:
                msg = f"the groups' {word}s differ (" + "; ".join(f"{k}: {v}" for k, v in sets.items()) + ")"
            else:
                continue
        else:
            values = {str(getattr(m, f)) for _, m in runs}
            if len(values) <= 1:
                continue
            msg = f"the runs' {word}s differ (" + "; ".join(f"{d}: {getattr(m, f)}" for d, m in runs) + ")"
        if not force:
            raise CompareError(msg + f"; pass {opt('--force', 'force=True')} to compare them anyway")
        warnings.append(f"compared with {opt('--force', 'force=True')} although " + msg)
    return warnings


# --------------------------------------------------------------------------------------- comparison
def _row_rng(seed: int, label: str) -> np.random.Generator:
    # One stream per row (and, with seeds, per cell), keyed by its label: an interval does not depend on
    # the other rows or groups.
    import numpy as np

    return np.random.default_rng([seed, zlib.crc32(label.encode())])


def pair_seeds(groups: Sequence[Group]) -> tuple[str, list[list[int]]]:
    """How the runs of several groups are paired as seeds, and per group its run indices in paired order.

    By layout seed (``seed`` of the manifest) where every group's runs have distinct layout seeds and
    the groups the same set (seed s of A with seed s of B); else by order (the k-th run of each group
    with the k-th), which needs groups of the same size. Anything else is refused."""
    seed_lists = [[m.seed for m in g.manifests] for g in groups]
    distinct = all(len(set(s)) == len(s) for s in seed_lists)
    if distinct and len({tuple(sorted(s)) for s in seed_lists}) == 1:
        keys = sorted(seed_lists[0])
        return "layout seed", [[s.index(k) for k in keys] for s in seed_lists]
    sizes = {g.name: len(g.dirs) for g in groups}
    if len(set(sizes.values())) > 1:
        raise CompareError(
            "seeds are paired across groups (by layout seed, else the k-th run of each with the k-th), "
            "but the groups have different numbers of runs ("
            + ", ".join(f"{k}: {v}" for k, v in sizes.items())
            + "); give every group the same seeds"
        )
    return "order", [list(range(len(g.dirs))) for g in groups]


# Per key, the episode's value in [0, 1] (None where the record has none: see the episode ids of each).
_EPISODE_VALUE: dict[str, Callable[[EpisodeRecord], float | None]] = {
    "sr": lambda r: float(r.success),
    "pl": metrics.episode_pl,
    "gc": metrics.episode_gc,
    "plw_gc": metrics.episode_plw_gc,
}
KEYS = tuple(_EPISODE_VALUE)  # sr, pl, gc, plw_gc: the order of a row's cells and its draws


def _stats(
    ys: list[np.ndarray], resamples: int, rng: np.random.Generator, level: float
) -> tuple[list[dict[str, Any]], np.ndarray | None]:
    """Single runs: per run its mean and paired-bootstrap interval; and the resampled means."""
    if len(ys[0]) == 0:
        return [{"mean": None, "std": None, "per_seed": [], "interval": None} for _ in ys], None
    boot = bootstrap_means(ys, resamples, rng)
    out = []
    for g, y in enumerate(ys):
        lo, hi = percentile_interval(100 * boot[:, g], level)
        mean = float(100 * y.mean())
        out.append({"mean": mean, "std": None, "per_seed": [mean], "interval": [lo, hi]})
    return out, boot


def _single_row(
    groups: Sequence[Group], ids: Mapping[str, list[str]], rng: np.random.Generator, resamples: int,
    level: float,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:  # fmt: skip
    """One row between single runs: the paired bootstrap over episodes and McNemar's test. ``ids``: per
    key of :data:`KEYS`, the episodes it is measured on; the keys draw from ``rng`` in that order."""
    import numpy as np

    def values(key: str) -> list[np.ndarray]:
        value = _EPISODE_VALUE[key]
        return [np.array([value(g.records[0][e]) for e in ids[key]], dtype=float) for g in groups]

    ys = {key: values(key) for key in KEYS}
    measured = {key: _stats(ys[key], resamples, rng, level) for key in KEYS}  # in order: SR, PL, then GC
    cells = {g.name: {key: measured[key][0][gi] for key in KEYS} for gi, g in enumerate(groups)}
    differences = []
    for gi in range(1, len(groups)):
        d: dict[str, Any] = {"a": groups[0].name, "b": groups[gi].name}
        for key, (stats, boot) in measured.items():
            if boot is None:
                d[key], d[f"{key}_interval"] = None, None
                continue
            d[key] = stats[gi]["mean"] - stats[0]["mean"]
            d[f"{key}_interval"] = list(percentile_interval(100 * (boot[:, gi] - boot[:, 0]), level))
        a, b = ys["sr"][0], ys["sr"][gi]
        only_a, only_b = int(((a == 1) & (b == 0)).sum()), int(((a == 0) & (b == 1)).sum())
        d["discordant"] = [only_a, only_b]
        d["mcnemar_p"] = mcnemar_exact(only_a, only_b)
        differences.append(d)
    return cells, differences


def _seeds_row(
    groups: Sequence[Group], orders: list[list[int]], ids: Mapping[str, list[str]], label: str,
    seed: int, resamples: int, level: float,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:  # fmt: skip
    """One row between groups of paired seeds: each group's mean over seeds with its trial-clustered
    interval (seeds held) and t-interval; each difference to the first group the same way. ``ids``: per
    key of :data:`KEYS`, the episodes it is measured on; every cell draws from its own stream."""
    import numpy as np

    def scores(g: int, key: str, eids: list[str]) -> dict[int, np.ndarray]:
        runs, value = [groups[g].records[i] for i in orders[g]], _EPISODE_VALUE[key]
        return {k: np.array([value(r[e]) for e in eids], dtype=float) for k, r in enumerate(runs)}

    def summary(values: dict[int, np.ndarray], eids: list[str], stream: str) -> dict[str, Any] | None:
        if not eids:
            return None
        return _seed_paired(values, eids, resamples, _row_rng(seed, f"{label}|{stream}"), level, None)

    cells: dict[str, Any] = {g.name: {} for g in groups}
    differences: list[dict[str, Any]] = [{"a": groups[0].name, "b": g.name} for g in groups[1:]]
    for key in KEYS:
        eids = ids[key]
        values = [scores(g, key, eids) for g in range(len(groups))]
        for g, group in enumerate(groups):
            r = summary(values[g], eids, f"{key}|{group.name}")
            per_seed = [] if r is None else list(r["per_seed"].values())
            cells[group.name][key] = {
                "mean": None if r is None else r["diff"],
                "std": float(np.std(per_seed, ddof=1)) if len(per_seed) > 1 else None,
                "per_seed": per_seed,
                "interval": None if r is None else [r["lo"], r["hi"]],
                "t_interval": None if r is None or r["t_lo"] is None else [r["t_lo"], r["t_hi"]],
            }
        for gi, d in enumerate(differences, start=1):
            diff = {k: values[gi][k] - values[0][k] for k in values[0]}
            r = summary(diff, eids, f"{key}|{d['b']}-{d['a']}")
            d[key] = None if r is None else r["diff"]
            d[f"{key}_interval"] = None if r is None else [r["lo"], r["hi"]]
            d[f"{key}_t_interval"] = None if r is None or r["t_lo"] is None else [r["t_lo"], r["t_hi"]]
            d[f"{key}_per_seed"] = [] if r is None else list(r["per_seed"].values())
    for d in differences:
        d["discordant"], d["mcnemar_p"] = None, None
    return cells, differences


def compare(
    groups: Sequence[Group], *, resamples: int = RESAMPLES, seed: int = 0, level: float = LEVEL
) -> dict[str, Any]:
    """Per type and overall, each group's SR, PL, GC and PLW-GC and each group's difference to the first,
    with bootstrap intervals, on the episodes all runs share (GC and PLW-GC on those every run counted
    goal conditions for: ``n_gc``, ``n_plw_gc``): between single runs the paired bootstrap over episodes
    and McNemar's p; between groups of seeds the trial-clustered, seed-paired bootstrap and the
    t-interval over seeds (seeds paired by :func:`pair_seeds`). Returns a JSON-able dict (``votabench
    compare --json`` prints it)."""
    if len(groups) < 2:
        raise CompareError(f"compare needs at least two runs (or two {opt('--group', 'groups')})")
    if resamples < 1:
        raise CompareError(f"{opt('--resamples', 'resamples')} must be at least 1")
    several = any(len(g.dirs) > 1 for g in groups)
    paired_by, orders = pair_seeds(groups) if several else (None, [[0] for _ in groups])
    all_runs = [recs for g in groups for recs in g.records]
    shared = [eid for eid in all_runs[0] if all(eid in r for r in all_runs[1:])]
    if not shared:
        raise CompareError("the runs share no episode; nothing to compare")
    ref = all_runs[0]
    left_out = [
        f"{d}: {len(r) - len(shared)} of its {len(r)} episodes are not in every run and are left out"
        for g in groups
        for d, r in zip(g.dirs, g.records, strict=True)
        if len(r) > len(shared)
    ]
    label_of = {eid: metrics.type_label(ref[eid]) for eid in shared}
    # PL needs one L* per episode: an episode that some run records without one, or with another one
    # than the first run (the data or the record differ), is left out of PL, and said so.
    lengths = {eid: {r[eid].expert_length for r in all_runs} for eid in shared}
    no_pl = [eid for eid in shared if None in lengths[eid] or len(lengths[eid]) > 1]
    no_length = sum(None in lengths[eid] for eid in no_pl)
    if no_length:
        left_out.append(
            f"{no_length} of the {len(shared)} shared episodes have no expert_length (L*) in some run "
            "and are left out of PL and PLW-GC"
        )
    if len(no_pl) > no_length:
        left_out.append(
            f"{len(no_pl) - no_length} of the {len(shared)} shared episodes have different expert_length "
            "(L*) values in the runs (their data or records differ) and are left out of PL and PLW-GC"
        )
    pl_ok = set(shared) - set(no_pl)
    rows = []
    for label in (*LABEL_ORDER, metrics.OVERALL):
        ids = shared if label == metrics.OVERALL else [e for e in shared if label_of[e] == label]
        if not ids:
            continue
        pl_ids = [e for e in ids if e in pl_ok]
        # GC on the episodes every run counted conditions for (runs of an older votabench have none);
        # PLW-GC weighs by L*, so it leaves out what PL leaves out
        gc_ids = [e for e in ids if all(metrics.episode_gc(r[e]) is not None for r in all_runs)]
        plw_ids = [e for e in gc_ids if e in pl_ok and metrics.episode_plw_gc(ref[e]) is not None]
        by_key = {"sr": ids, "pl": pl_ids, "gc": gc_ids, "plw_gc": plw_ids}
        if several:
            cells, differences = _seeds_row(groups, orders, by_key, label, seed, resamples, level)
        else:
            cells, differences = _single_row(groups, by_key, _row_rng(seed, label), resamples, level)
        row: dict[str, Any] = {"label": label, "n": len(ids), "n_pl": len(pl_ids)}
        row |= {"n_gc": len(gc_ids), "n_plw_gc": len(plw_ids)}
        if several:
            row["n_trials"] = len({trial_of(e) for e in ids})
        rows.append({**row, "groups": cells, "differences": differences})
    m0 = groups[0].manifests[0]
    return {
        "groups": [
            {
                "name": g.name,
                "runs": [str(g.dirs[i]) for i in order],
                "policies": [g.manifests[i].policy for i in order],
                "seeds": [g.manifests[i].seed for i in order],
                "n_episodes": [len(g.records[i]) for i in order],
            }
            for g, order in zip(groups, orders, strict=True)
        ],
        "settings": {f: getattr(m0, f) for f in CHECKED_FIELDS},
        "n_shared": len(shared),
        "method": f"trial-clustered bootstrap, seeds paired by {paired_by}"
        if several
        else "paired bootstrap over episodes",
        "paired_by": paired_by,
        "resamples": resamples,
        "seed": seed,
        "level": level,
        "rows": rows,
        "warnings": left_out + [w for g in groups for w in g.warnings],
    }


# --------------------------------------------------------------------------------------- rendering
def format_p(p: float | None) -> str:
    if p is None:
        return "–"
    if p == 0.0:
        return "<1e-300"
    return "1" if p == 1.0 else f"{p:.2g}"


_NAMES = {"sr": "SR", "pl": "PL", "gc": "GC", "plw_gc": "PLW-GC"}


def _cell(stats: Mapping[str, Any], several: bool) -> str:
    if stats["mean"] is None:
        return "–"
    if not several:
        return _num(stats["mean"])
    std = "" if stats["std"] is None else f" ± {stats['std']:.2f}"
    return f"{stats['mean']:.2f}{std} {_fmt_interval(tuple(stats['interval']))}"


def _interval_cell(ci: Sequence[float] | None) -> str:
    return _fmt_interval(None if ci is None else (ci[0], ci[1]), True)


def markdown(result: Mapping[str, Any], *, warnings: bool = True) -> str:
    """The comparison as markdown: SR and PL (GC and PLW-GC where the runs have them) of each run, then one
    table per difference to the first; then its warnings, unless ``warnings`` is False (the command prints
    them on stderr)."""
    groups = [g["name"] for g in result["groups"]]
    several = result.get("paired_by") is not None
    s = result["settings"]
    pct = f"{100 * result['level']:g}%"
    lines = [
        f"Compared on the {result['n_shared']} episodes the runs share (split {s['split']}, backend "
        f"{s['backend']}, rules {s['rules']}, layout seed {s['seed']}). "
        f"Intervals: {pct}, {result['method']}, {result['resamples']:,} resamples, seed {result['seed']}"
        + ("; p: McNemar's exact test on the discordant episodes." if not several else "."),
        "",
    ]
    if several:
        pairs = (
            "the k-th run of each group with the k-th"
            if result["paired_by"] == "order"
            else "layout seeds " + ", ".join(str(v) for v in result["groups"][0]["seeds"])
        )
        lines += [
            f"Each cell: mean ± std over seeds [{pct} interval, trials resampled, seeds held]. "
            f"Seeds paired by {result['paired_by']}: {pairs}.",
            "",
        ]
    # GC and PLW-GC where the runs counted goal conditions (runs of an older votabench did not)
    with_gc = any(row.get("n_gc") for row in result["rows"])
    keys = [k for k in KEYS if with_gc or k in ("sr", "pl")]
    trials = ["trials"] if several else []
    head = ["type", "n", *trials, *[f"{g} {_NAMES[k]}" for g in groups for k in keys]]
    lines += ["| " + " | ".join(head) + " |", "|:---|" + "---:|" * (len(head) - 1)]
    for row in result["rows"]:
        cells = [metrics.paper_label(row["label"]), str(row["n"])]
        cells += [str(row["n_trials"])] if several else []
        for g in groups:
            cells += [_cell(row["groups"][g][k], several) for k in keys]
        lines.append("| " + " | ".join(cells) + " |")
    for k in range(1, len(groups)):
        a, b = groups[0], groups[k]
        lines += ["", f"**{b} − {a}** (percentage points; positive: {b} is higher)", ""]
        if several:
            head = ["type", "n", "trials"]
            for m in keys:
                head += [f"Δ{_NAMES[m]}", f"{pct} interval (trials)", f"{pct} t-interval (seeds)"]
                head.append("per seed")
        else:
            head = ["type", "n", "ΔSR", f"{pct} interval", "McNemar p", f"only {a} / only {b}"]
            for m in keys[1:]:
                head += [f"Δ{_NAMES[m]}", f"{pct} interval"]
        lines += ["| " + " | ".join(head) + " |", "|:---|" + "---:|" * (len(head) - 1)]
        for row in result["rows"]:
            d = row["differences"][k - 1]
            cells = [metrics.paper_label(row["label"]), str(row["n"])]
            if several:
                cells.append(str(row["n_trials"]))
                for m in keys:
                    per_seed = ", ".join(_num(v, True) for v in d[f"{m}_per_seed"]) or "–"
                    cells += [_num(d[m], True), _interval_cell(d[f"{m}_interval"])]
                    cells += [_interval_cell(d[f"{m}_t_interval"]), per_seed]
            else:
                cells += [_num(d["sr"], True), _interval_cell(d["sr_interval"])]
                cells += [format_p(d["mcnemar_p"]), "{} / {}".format(*d["discordant"])]
                for m in keys[1:]:
                    cells += [_num(d[m], True), _interval_cell(d[f"{m}_interval"])]
            lines.append("| " + " | ".join(cells) + " |")
    if warnings and result["warnings"]:
        lines += ["", *[f"warning: {w}" for w in result["warnings"]]]
    return "\n".join(lines) + "\n"


def plot(result: Mapping[str, Any], path: Path) -> Path:
    """Differences to the first run with their intervals, per type, SR and PL side by side."""
    try:
        import matplotlib
    except ImportError:
        raise CompareError(
            f"{opt('--plot', 'plot')} needs matplotlib: install the plots extra "
            "(pip install 'votabench[plots]')"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    labels = [f"{metrics.paper_label(r['label'])}\nn={r['n']}" for r in rows]
    n_diff = len(result["groups"]) - 1
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), dpi=110, sharey=True)
    for ax, key in zip(axes, ("sr", "pl"), strict=True):
        for k in range(n_diff):
            xs: list[float] = []
            ys: list[float] = []
            err: list[list[float]] = [[], []]
            for i, r in enumerate(rows):
                d = r["differences"][k]
                if d[key] is None:
                    continue
                lo, hi = d[f"{key}_interval"]
                xs.append(i + (k - (n_diff - 1) / 2) * 0.18)
                ys.append(d[key])
                err[0].append(max(0.0, d[key] - lo))
                err[1].append(max(0.0, hi - d[key]))
            name = f"{rows[0]['differences'][k]['b']} − {rows[0]['differences'][k]['a']}"
            ax.errorbar(xs, ys, yerr=err, fmt="o", capsize=3, ms=4, label=name)
        ax.axhline(0, color="#777", lw=0.8)
        ax.axvline(len(rows) - 1.5, color="#bbb", lw=0.8, ls=":")
        ax.set_xticks(range(len(rows)), labels, fontsize=7)
        ax.set_title(f"Δ{key.upper()} (points) with {100 * result['level']:g}% intervals", fontsize=10)
        ax.spines[["top", "right"]].set_visible(False)
    axes[0].set_ylabel("difference, percentage points")
    axes[0].legend(fontsize=8, frameon=False)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
