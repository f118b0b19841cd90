"""Per-episode scores of runs, mean ± std over seeds, and a paired bootstrap over episodes.

The paired bootstrap is the project's own (:func:`votabench.scoring.compare.paired_bootstrap_interval`, the
one behind ``votabench compare``), applied to per-episode means over seeds.
"""

from __future__ import annotations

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
