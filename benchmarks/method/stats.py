"""Per-episode scores of runs, mean ± std over seeds, and the intervals of the method tables.

Round one's paired bootstrap over episodes is the project's own
(:func:`votabench.scoring.compare.paired_bootstrap_interval`, the one behind ``votabench compare``),
applied to per-episode means over seeds. Round two's intervals come from the per-episode outcomes file
(``outcomes.jsonl``, below) through the trial-clustered, seed-paired bootstrap
(:func:`votabench.scoring.compare.clustered_paired_interval`, the one behind ``votabench compare
--group``) and the seeds' t-interval; ``recompute_intervals.py`` prints them.
"""

from __future__ import annotations

import gzip
import json
import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def episode_scores(run_dir: Path) -> dict[str, tuple[float, float | None]]:
    """``episode_id -> (success 0/100, PL 0-100 or None)`` of one ``votabench eval`` run directory
    (read through the project's one run-directory reader)."""
    from votabench.runs.rundir import read_episodes
    from votabench.scoring.metrics import episode_pl

    records, _problems = read_episodes(Path(run_dir))
    out: dict[str, tuple[float, float | None]] = {}
    for r in records:
        pl = episode_pl(r)
        out[r.episode_id] = (100.0 * bool(r.success), None if pl is None else 100.0 * pl)
    return out


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for a single value)."""
    vals = [float(v) for v in values]
    if not vals:
        return math.nan, math.nan
    return statistics.fmean(vals), (statistics.stdev(vals) if len(vals) > 1 else 0.0)


def paired_bootstrap(
    a: Mapping[str, Sequence[float]],
    b: Mapping[str, Sequence[float]],
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> dict[str, Any]:
    """The mean over episodes of ``mean_seeds(a) - mean_seeds(b)`` and its percentile bootstrap interval.

    ``a`` and ``b`` map an episode id to that episode's scores over seeds (same seeds, same order).
    Episodes are resampled with replacement (the pairing: one draw takes both methods' scores of an
    episode); seeds are averaged within an episode first, so seed noise is kept, not resampled.
    """
    ids = sorted(set(a) & set(b))
    if not ids:
        return {"n_episodes": 0, "diff": None, "low": None, "high": None}
    from votabench.scoring.compare import paired_bootstrap_interval

    ma = [statistics.fmean(a[i]) for i in ids]
    mb = [statistics.fmean(b[i]) for i in ids]
    # interval of mean(ma) - mean(mb): the shared function gives mean(second) - mean(first)
    low, high = paired_bootstrap_interval(mb, ma, resamples=n_boot, seed=seed, level=level)
    return {
        "n_episodes": len(ids),
        "diff": statistics.fmean(ma) - statistics.fmean(mb),
        "low": low,
        "high": high,
        "level": level,
        "n_boot": n_boot,
    }


# ------------------------------------------------------------------ per-episode outcomes and their intervals
# The compact outcomes file (``outcomes.jsonl``) holds one JSON line per (method, lr, seed, split,
# episode): ``{"method", "lr", "seed", "split", "episode", "success", "pl"}``, success 0/1, PL in [0, 1]
# (null for episodes without an expert length, e.g. train/dev), lr null for models with none (S).
# Every interval of the method tables is computed from it, so the repository can recompute them.
OUTCOME_KEYS = ("method", "lr", "seed", "split", "episode", "success", "pl")
METHOD_LABELS = {"S": "SFT (S)", "sft-cont": "SFT-continued", "dpo": "DPO", "d2po": "D²PO"}
# The comparisons docs/method.md reports (D²PO against each comparator) and the splits of each.
COMPARISONS = (("d2po", "dpo"), ("d2po", "sft-cont"))
SPLIT_SETS = (("seen", "unseen"), ("seen",), ("unseen",))

Arm = tuple[str, float | None]  # (method, lr): one trained model per seed


class OutcomesError(ValueError):
    """An outcomes file or request that cannot give an interval; the message is one line."""


def outcome_rows(
    run_dir: Path, *, method: str, lr: float | None, seed: int, split: str
) -> list[dict[str, Any]]:
    """The outcomes lines of one ``votabench eval`` run directory, one per episode."""
    from votabench.runs.rundir import read_episodes
    from votabench.scoring.metrics import episode_pl

    records, _problems = read_episodes(Path(run_dir))
    return [
        {
            "method": method,
            "lr": lr,
            "seed": seed,
            "split": split,
            "episode": r.episode_id,
            "success": int(bool(r.success)),
            "pl": episode_pl(r),
        }
        for r in records
    ]


def write_outcomes(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write outcomes lines (compact JSON, keys in :data:`OUTCOME_KEYS` order), atomically."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    lines = (json.dumps({k: r[k] for k in OUTCOME_KEYS}, separators=(",", ":")) for r in rows)
    tmp.write_text("".join(line + "\n" for line in lines))
    tmp.replace(path)


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _line_problem(row: Any) -> str | None:
    if not isinstance(row, dict):
        return "not a JSON object"
    missing = [k for k in OUTCOME_KEYS if k not in row]
    if missing:
        return f"missing {', '.join(missing)}"
    for k in ("method", "split", "episode"):
        if not isinstance(row[k], str) or not row[k]:
            return f"{k} must be a non-empty string (got {row[k]!r})"
    if row["lr"] is not None and not (_number(row["lr"]) and row["lr"] > 0):
        return f"lr must be a positive number or null (got {row['lr']!r})"
    if not isinstance(row["seed"], int) or isinstance(row["seed"], bool):
        return f"seed must be an integer (got {row['seed']!r})"
    if row["success"] not in (0, 1):  # True/False are 1/0
        return f"success must be 0 or 1 (got {row['success']!r})"
    if row["pl"] is not None and not (_number(row["pl"]) and 0 <= row["pl"] <= 1):
        return f"pl must be a number in [0, 1] or null (got {row['pl']!r})"
    return None


def read_outcomes(path: Path) -> list[dict[str, Any]]:
    """The outcomes lines of ``path`` (gzip-compressed if it ends in ``.gz``), checked: a bad or repeated
    line is an :class:`OutcomesError` naming the file and line."""
    path = Path(path)
    try:
        text = gzip.decompress(path.read_bytes()).decode() if path.suffix == ".gz" else path.read_text()
    except (OSError, EOFError) as e:
        raise OutcomesError(f"{path}: cannot read it ({getattr(e, 'strerror', None) or e})") from None
    rows, seen = [], set()
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:
            raise OutcomesError(f"{path}:{i}: not valid JSON") from None
        problem = _line_problem(row)
        if problem:
            raise OutcomesError(f"{path}:{i}: {problem}")
        key = tuple(row[k] for k in OUTCOME_KEYS[:5])
        if key in seen:
            raise OutcomesError(
                f"{path}:{i}: a second line for {dict(zip(OUTCOME_KEYS[:5], key, strict=True))}"
            )
        seen.add(key)
        rows.append(row)
    if not rows:
        raise OutcomesError(f"{path}: no outcomes")
    return rows


def _sr_by_seed(rows: Sequence[Mapping[str, Any]]) -> dict[int, float]:
    by_seed: dict[int, list[int]] = {}
    for r in rows:
        by_seed.setdefault(r["seed"], []).append(int(r["success"]))
    return {s: 100 * statistics.fmean(v) for s, v in by_seed.items()}


def _lr_order(lr: float | None) -> float:
    return -1.0 if lr is None else lr


def pick_lrs(outcomes: Sequence[Mapping[str, Any]], split: str = "dev") -> dict[str, float | None]:
    """Each method's learning rate: the one with the highest mean SR over seeds on ``split``, a tie going
    to the smaller lr; a method with one lr keeps it. Methods with several lrs and no ``split``
    outcomes are left out (they need an explicit pick)."""
    lrs: dict[str, set[float | None]] = {}
    dev: dict[Arm, list[Mapping[str, Any]]] = {}
    for r in outcomes:
        lrs.setdefault(r["method"], set()).add(r["lr"])
        if r["split"] == split:
            dev.setdefault((r["method"], r["lr"]), []).append(r)
    picks: dict[str, float | None] = {}
    for method, options in lrs.items():
        if len(options) == 1:
            picks[method] = next(iter(options))
            continue
        scored = [(lr, _sr_by_seed(dev[(method, lr)])) for lr in options if (method, lr) in dev]
        if len(scored) < len(options):
            continue
        # rounded: equal success counts give equal means, whatever the order of the float sums
        best = max(round(statistics.fmean(s.values()), 9) for _, s in scored)
        tied = [lr for lr, s in scored if round(statistics.fmean(s.values()), 9) == best]
        picks[method] = min(tied, key=_lr_order)
    return picks


def arm_scores(
    outcomes: Sequence[Mapping[str, Any]], arm: Arm, splits: Sequence[str], metric: str
) -> dict[int, dict[str, float]]:
    """``seed -> "<split>/<episode>" -> score`` (success 0/1 or PL) of one arm over ``splits``; PL leaves
    out the episodes without one."""
    out: dict[int, dict[str, float]] = {}
    for r in outcomes:
        if (r["method"], r["lr"]) == arm and r["split"] in splits:
            value = r["success"] if metric == "sr" else r["pl"]
            if value is not None:
                out.setdefault(r["seed"], {})[f"{r['split']}/{r['episode']}"] = float(value)
    return out


def clustered_comparison(
    outcomes: Sequence[Mapping[str, Any]],
    a: Arm,
    b: Arm,
    splits: Sequence[str],
    metric: str,
    resamples: int = 10_000,
    seed: int = 0,
) -> dict[str, Any]:
    """A − B on the union of ``splits`` with the trial-clustered, seed-paired bootstrap
    (:func:`votabench.scoring.compare.clustered_paired_interval`; trials resampled within each split)
    and the seeds' t-interval. PL is compared on the episodes with a PL in every seed of both arms."""
    from votabench.scoring.compare import CompareError, clustered_paired_interval

    sa, sb = arm_scores(outcomes, a, splits, metric), arm_scores(outcomes, b, splits, metric)
    for arm, sc in ((a, sa), (b, sb)):
        if not sc:
            raise OutcomesError(f"no {metric.upper()} outcomes of {arm_name(arm)} on {'+'.join(splits)}")
    if metric == "pl":
        keep = set.intersection(*(set(v) for v in [*sa.values(), *sb.values()]))
        sa = {s: {e: v for e, v in sc.items() if e in keep} for s, sc in sa.items()}
        sb = {s: {e: v for e, v in sc.items() if e in keep} for s, sc in sb.items()}
    keys = {e for sc in (*sa.values(), *sb.values()) for e in sc}
    try:
        r = clustered_paired_interval(
            sa, sb, resamples=resamples, seed=seed, splits={e: e.partition("/")[0] for e in keys}
        )
    except CompareError as e:
        raise OutcomesError(f"{arm_name(a)} vs {arm_name(b)} on {'+'.join(splits)}: {e}") from None
    return {"a": arm_name(a), "b": arm_name(b), "split": "+".join(splits), "metric": metric, **r}


def arm_name(arm: Arm) -> str:
    method, lr = arm
    return METHOD_LABELS.get(method, method) + ("" if lr is None else f" (lr {lr:g})")


def interval_rows(
    outcomes: Sequence[Mapping[str, Any]],
    picks: Mapping[str, float | None] | None = None,
    comparisons: Sequence[tuple[str, str]] = COMPARISONS,
    resamples: int = 10_000,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Every comparison the docs give: each pair of methods at its picked lr (``picks``, else
    :func:`pick_lrs` on dev), on seen ∪ unseen, seen and unseen, for SR and PL."""
    chosen = {**pick_lrs(outcomes), **(picks or {})}
    rows = []
    for ma, mb in comparisons:
        for m in (ma, mb):
            lrs = sorted({r["lr"] for r in outcomes if r["method"] == m}, key=_lr_order)
            if not lrs:
                raise OutcomesError(f"method {m!r} is not in the outcomes")
            if m not in chosen:
                raise OutcomesError(
                    f"method {m!r} has lrs {lrs} and no dev outcomes to pick one: pass --lr {m}=LR"
                )
        for splits in SPLIT_SETS:
            for metric in ("sr", "pl"):
                rows.append(
                    clustered_comparison(
                        outcomes, (ma, chosen[ma]), (mb, chosen[mb]), splits, metric, resamples, seed
                    )
                )
    return rows


def seed_t_rows(
    result: Mapping[str, Any], comparisons: Sequence[tuple[str, str]] = COMPARISONS
) -> list[dict[str, Any]]:
    """The seeds' t-intervals from a ``results.json`` that holds per-seed rows only (round one: no
    per-episode outcomes were committed, so no trial-clustered interval can be recomputed from it).
    Seen ∪ unseen per seed is the episode-weighted mean of the two splits (every seen/unseen episode
    has an expert length, so PL weighs the same way)."""
    from votabench.scoring.compare import t_interval

    by = {(r["method"], r["split"], r["seed"]): r for r in result["rows"]}
    seeds = sorted({r["seed"] for r in result["rows"]})
    out = []
    for ma, mb in comparisons:
        for splits in SPLIT_SETS:
            for metric in ("sr", "pl"):
                per_seed = {}
                for s in seeds:
                    values = []
                    for m in (ma, mb):
                        if any((m, sp, s) not in by for sp in splits):
                            raise OutcomesError(f"no {m} row for seed {s} on {'+'.join(splits)}")
                        rs = [by[(m, sp, s)] for sp in splits]
                        n = sum(r["n"] for r in rs)
                        values.append(sum(r[metric] * r["n"] for r in rs) / n)
                    per_seed[s] = values[0] - values[1]
                t = t_interval(list(per_seed.values())) or (None, None)
                out.append(
                    {
                        "a": arm_name((ma, None)),
                        "b": arm_name((mb, None)),
                        "split": "+".join(splits),
                        "metric": metric,
                        "diff": statistics.fmean(per_seed.values()),
                        "lo": None,  # the trial-clustered bootstrap needs per-episode outcomes
                        "hi": None,
                        "per_seed": per_seed,
                        "t_lo": t[0],
                        "t_hi": t[1],
                        "n_trials": None,
                        "n_episodes": sum(by[(ma, sp, seeds[0])]["n"] for sp in splits),
                    }
                )
    return out


def _pp(v: float | None) -> str:
    return "–" if v is None else f"{v:+.2f}"


def interval_markdown(rows: Sequence[Mapping[str, Any]], level: float = 0.95) -> str:
    """The comparisons as one markdown table (points; positive: the first method is higher)."""
    pct = f"{100 * level:g}%"
    lines = [
        f"| comparison | split | metric | trials | episodes | difference | {pct} interval (trials resampled, "
        f"seeds paired) | {pct} t-interval (seeds) | per seed |",
        "|:---|:---|:---|---:|---:|---:|:---|:---|:---|",
    ]
    for r in rows:
        boot = "–" if r["lo"] is None else f"[{_pp(r['lo'])}, {_pp(r['hi'])}]"
        t = "–" if r["t_lo"] is None else f"[{_pp(r['t_lo'])}, {_pp(r['t_hi'])}]"
        per_seed = ", ".join(f"{s}: {_pp(v)}" for s, v in r["per_seed"].items())
        split = r["split"].replace("+", " ∪ ")
        trials = "–" if r["n_trials"] is None else str(r["n_trials"])
        cells = [f"{r['a']} − {r['b']}", split, r["metric"].upper(), trials, str(r["n_episodes"])]
        cells += [_pp(r["diff"]), boot, t, per_seed]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
