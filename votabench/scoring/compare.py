"""Honest comparisons of runs: paired bootstrap intervals, McNemar's exact test and Wilson intervals.

Every run directory holds every episode, so two runs on the same episodes can be compared *paired*:
each episode is its own control. ``votabench compare`` (docs/metrics.md, "Comparing runs") uses:

* **the paired bootstrap** for the difference of SR, PL, GC or PLW-GC: resample the shared episodes with
  replacement (the same episodes for every run), recompute each run's mean, take the difference; the
  95% interval is the 2.5 and 97.5 percentiles of 10,000 such differences (seeded: same inputs, same
  interval). A difference that is the same on every episode (two identical runs) gives a zero-width
  interval: no resample can change it;
* **the hierarchical bootstrap** for several seeds of one method (``--group``): each resample draws the
  episodes (shared by all groups, so the comparison stays paired on episodes), then, per group, the seeds
  with replacement; a group's value is the mean over its drawn seeds of their means over the drawn
  episodes. The interval covers both sources of noise, the seed and the episode sample. With one seed
  per group it is exactly the paired bootstrap;
* **McNemar's exact test** for SR between two single runs: under "no difference", each episode that one
  run solves and the other does not (a discordant pair) is equally likely to go either way, so the
  smaller count is binomial(discordant, 1/2); the two-sided p is twice its tail, at most 1. It needs only
  integers (no scipy);
* **the Wilson interval** for one run's SR (``votabench report``, the leaderboard): the score interval of
  a binomial proportion, which stays inside [0, 100] and is honest near 0 and 100, where the normal
  approximation is not.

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

    Each group is an array ``(seeds, episodes)`` over the same episodes (same columns in every group).
    Per resample: one draw of the episodes with replacement, shared by all groups (paired), then per group
    with more than one seed a draw of its seeds; the value is the mean over drawn seeds and episodes.
    """
    import numpy as np

    n_e = groups[0].shape[1]
    out = np.empty((resamples, len(groups)))
    for start in range(0, resamples, _CHUNK):
        c = min(_CHUNK, resamples - start)
        idx_e = rng.integers(0, n_e, size=(c, n_e))
        for g, y in enumerate(groups):
            n_s = y.shape[0]
            if n_s == 1:
                out[start : start + c, g] = y[0][idx_e].mean(axis=1)
                continue
            idx_s = rng.integers(0, n_s, size=(c, n_s))
            weights = np.zeros((c, n_s))
            np.add.at(weights, (np.arange(c)[:, None], idx_s), 1.0)
            col_means = weights @ y / n_s  # per resample: each episode's mean over the drawn seeds
            out[start : start + c, g] = np.take_along_axis(col_means, idx_e, axis=1).mean(axis=1)
    return out


def paired_bootstrap_interval(
    a: Sequence[float], b: Sequence[float], resamples: int = RESAMPLES, seed: int = 0, level: float = LEVEL
) -> tuple[float, float]:
    """The paired bootstrap interval of ``mean(b) - mean(a)`` (in the data's units) over paired values."""
    import numpy as np

    ya, yb = np.asarray(a, dtype=float)[None, :], np.asarray(b, dtype=float)[None, :]
    if ya.shape != yb.shape or ya.shape[1] == 0:
        raise ValueError("a and b must be non-empty and of the same length")
    means = bootstrap_means([ya, yb], resamples, np.random.default_rng(seed))
    return percentile_interval(means[:, 1] - means[:, 0], level)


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
        raise CompareError(f"--group expects NAME=DIR,DIR,... (got {spec!r})")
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
            raise CompareError(msg + "; pass --force to compare them anyway")
        warnings.append("compared with --force although " + msg)
    return warnings


# --------------------------------------------------------------------------------------- comparison
def _values(
    groups: Sequence[Group], ids: Sequence[str], value: Callable[[EpisodeRecord], float | None]
) -> list[np.ndarray]:
    """Per group, ``(runs, episodes)`` of ``value`` on ``ids`` (which all have one)."""
    import numpy as np

    return [
        np.array([[value(r[e]) for e in ids] for r in g.records], dtype=float).reshape(
            len(g.records), len(ids)
        )
        for g in groups
    ]


def _row_rng(seed: int, label: str) -> np.random.Generator:
    # One stream per row, keyed by its label: a row's interval does not depend on the other rows.
    import numpy as np

    return np.random.default_rng([seed, zlib.crc32(label.encode())])


def _stats(
    ys: list[np.ndarray], resamples: int, rng: np.random.Generator, level: float
) -> tuple[list[dict[str, Any]], np.ndarray | None]:
    """Per group: mean, std over seeds, per-seed values, interval; and the resampled means."""
    if ys[0].shape[1] == 0:
        return [{"mean": None, "std": None, "per_seed": [], "interval": None} for _ in ys], None
    boot = bootstrap_means(ys, resamples, rng)
    out = []
    for g, y in enumerate(ys):
        per_seed = (100 * y.mean(axis=1)).tolist()
        lo, hi = percentile_interval(100 * boot[:, g], level)
        out.append(
            {
                "mean": float(100 * y.mean()),
                "std": float(100 * y.mean(axis=1).std(ddof=1)) if y.shape[0] > 1 else None,
                "per_seed": per_seed,
                "interval": [lo, hi],
            }
        )
    return out, boot


def compare(
    groups: Sequence[Group], *, resamples: int = RESAMPLES, seed: int = 0, level: float = LEVEL
) -> dict[str, Any]:
    """Per type and overall, each group's SR, PL, GC and PLW-GC and each group's difference to the first,
    with bootstrap intervals (and McNemar's p between single runs), on the episodes all runs share (GC on
    those that every run counted goal conditions for: ``n_gc``).
    Returns a JSON-able dict (``votabench compare --json`` prints it)."""
    import numpy as np

    if len(groups) < 2:
        raise CompareError("compare needs at least two runs (or two --group)")
    if resamples < 1:
        raise CompareError("--resamples must be at least 1")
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
    rows = []
    for label in (*LABEL_ORDER, metrics.OVERALL):
        ids = shared if label == metrics.OVERALL else [e for e in shared if label_of[e] == label]
        if not ids:
            continue
        rng = _row_rng(seed, label)
        sr = [np.array([[float(r[e].success) for e in ids] for r in g.records]) for g in groups]
        pl_ids = [e for e in ids if metrics.episode_pl(ref[e]) is not None]
        pl = [np.array([[metrics.episode_pl(r[e]) for e in pl_ids] for r in g.records]) for g in groups]
        pl = [y.reshape(len(g.records), len(pl_ids)) for y, g in zip(pl, groups, strict=True)]
        sr_stats, sr_boot = _stats(sr, resamples, rng, level)
        pl_stats, pl_boot = _stats(pl, resamples, rng, level)
        # GC on the episodes every run counted conditions for (runs of an older votabench have none);
        # drawn after SR and PL, so their intervals are the same as without GC.
        gc_ids = [e for e in ids if all(metrics.episode_gc(r[e]) is not None for r in all_runs)]
        plw_ids = [e for e in gc_ids if metrics.episode_plw_gc(ref[e]) is not None]
        gc = _values(groups, gc_ids, metrics.episode_gc)
        plw = _values(groups, plw_ids, metrics.episode_plw_gc)
        gc_stats, gc_boot = _stats(gc, resamples, rng, level)
        plw_stats, plw_boot = _stats(plw, resamples, rng, level)
        per_group = zip(groups, sr_stats, pl_stats, gc_stats, plw_stats, strict=True)
        row: dict[str, Any] = {
            "label": label,
            "n": len(ids),
            "n_pl": len(pl_ids),
            "n_gc": len(gc_ids),
            "n_plw_gc": len(plw_ids),
            "groups": {g.name: {"sr": s, "pl": p, "gc": c, "plw_gc": w} for g, s, p, c, w in per_group},
            "differences": [],
        }
        measured = (
            ("sr", sr_stats, sr_boot),
            ("pl", pl_stats, pl_boot),
            ("gc", gc_stats, gc_boot),
            ("plw_gc", plw_stats, plw_boot),
        )
        for gi in range(1, len(groups)):
            d: dict[str, Any] = {"a": groups[0].name, "b": groups[gi].name}
            for key, stats, boot in measured:
                if boot is None:
                    d[key], d[f"{key}_interval"] = None, None
                    continue
                d[key] = stats[gi]["mean"] - stats[0]["mean"]
                d[f"{key}_interval"] = list(percentile_interval(100 * (boot[:, gi] - boot[:, 0]), level))
            if len(groups[0].records) == 1 and len(groups[gi].records) == 1:
                a, b = sr[0][0], sr[gi][0]
                only_a, only_b = int(((a == 1) & (b == 0)).sum()), int(((a == 0) & (b == 1)).sum())
                d["discordant"] = [only_a, only_b]
                d["mcnemar_p"] = mcnemar_exact(only_a, only_b)
            else:
                d["discordant"], d["mcnemar_p"] = None, None
            row["differences"].append(d)
        rows.append(row)
    several = any(len(g.dirs) > 1 for g in groups)
    m0 = groups[0].manifests[0]
    return {
        "groups": [
            {
                "name": g.name,
                "runs": [str(d) for d in g.dirs],
                "policies": [m.policy for m in g.manifests],
                "seeds": [m.seed for m in g.manifests],
                "n_episodes": [len(r) for r in g.records],
            }
            for g in groups
        ],
        "settings": {f: getattr(m0, f) for f in CHECKED_FIELDS},
        "n_shared": len(shared),
        "method": "hierarchical bootstrap (seeds, then episodes)"
        if several
        else "paired bootstrap over episodes",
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


def markdown(result: Mapping[str, Any]) -> str:
    """The comparison as markdown: SR and PL (GC and PLW-GC where the runs have them) of each run, then one
    table per difference to the first."""
    groups = [g["name"] for g in result["groups"]]
    several = result["method"].startswith("hierarchical")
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
        lines += [f"Each cell: mean ± std over seeds [{pct} interval over seeds and episodes].", ""]
    # GC and PLW-GC where the runs counted goal conditions (runs of an older votabench did not)
    with_gc = any(row.get("n_gc") for row in result["rows"])
    keys = [k for k in ("sr", "pl", "gc", "plw_gc") if with_gc or k in ("sr", "pl")]
    head = ["type", "n", *[f"{g} {_NAMES[k]}" for g in groups for k in keys]]
    lines += ["| " + " | ".join(head) + " |", "|:---|" + "---:|" * (len(head) - 1)]
    for row in result["rows"]:
        cells = [metrics.paper_label(row["label"]), str(row["n"])]
        for g in groups:
            cells += [_cell(row["groups"][g][k], several) for k in keys if k in row["groups"][g]]
        lines.append("| " + " | ".join(cells) + " |")
    for k in range(1, len(groups)):
        a, b = groups[0], groups[k]
        lines += ["", f"**{b} − {a}** (percentage points; positive: {b} is higher)", ""]
        head = ["type", "n", "ΔSR", f"{pct} interval"]
        head += [] if several else ["McNemar p", f"only {a} / only {b}"]
        for key in keys[1:]:
            head += [f"Δ{_NAMES[key]}", f"{pct} interval"]
        lines += ["| " + " | ".join(head) + " |", "|:---|" + "---:|" * (len(head) - 1)]
        for row in result["rows"]:
            d = row["differences"][k - 1]
            cells = [metrics.paper_label(row["label"]), str(row["n"]), _num(d["sr"], True)]
            cells.append(_fmt_interval(d["sr_interval"] and tuple(d["sr_interval"]), True))
            if not several:
                cells += [format_p(d["mcnemar_p"]), "{} / {}".format(*d["discordant"])]
            for key in keys[1:]:
                interval = d.get(f"{key}_interval")
                cells += [_num(d.get(key), True), _fmt_interval(interval and tuple(interval), True)]
            lines.append("| " + " | ".join(cells) + " |")
    if result["warnings"]:
        lines += ["", *[f"warning: {w}" for w in result["warnings"]]]
    return "\n".join(lines) + "\n"


def plot(result: Mapping[str, Any], path: Path) -> Path:
    """Differences to the first run with their intervals, per type, SR and PL side by side."""
    try:
        import matplotlib
    except ImportError:
        raise CompareError(
            "--plot needs matplotlib: install the plots extra (pip install 'votabench[plots]')"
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
