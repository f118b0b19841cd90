"""The report's plots (matplotlib, from the ``plots`` extra, imported lazily): SR/PL per task type, the
error analysis, and the step outcomes per step index."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from votabench.data.models import LABEL_ORDER
from votabench.report.run import ReportError
from votabench.runs.records import EpisodeRecord
from votabench.scoring import analysis as an
from votabench.scoring import metrics


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise ReportError(
            "plots need matplotlib: install the plots extra (pip install 'votabench[plots]'), "
            "or run `votabench report --no-plots`"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, ax: Any, path: Path) -> Path:
    """The house style's last touches (no top/right frame, tight layout), written and closed."""
    ax.spines[["top", "right"]].set_visible(False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_sr_pl(summary: dict[str, Any], path: Path, title: str = "") -> Path:
    """Grouped bars: SR and PL per type label and overall, with n per type under the labels."""
    plt = _pyplot()
    labels = [*LABEL_ORDER, metrics.OVERALL]
    rows = [summary["by_type"].get(lab, {}) for lab in LABEL_ORDER] + [summary]
    sr = [r.get("sr") or 0.0 for r in rows]
    pl = [r.get("pl") or 0.0 for r in rows]
    ns = [r.get("n", r.get("n_episodes", 0)) for r in rows]
    fig, ax = plt.subplots(figsize=(9, 3.8), dpi=110)
    xs = range(len(labels))
    b1 = ax.bar([x - 0.2 for x in xs], sr, 0.4, label="SR", color="#3b6ea8")
    b2 = ax.bar([x + 0.2 for x in xs], pl, 0.4, label="PL", color="#e39b3b")
    for bars in (b1, b2):
        ax.bar_label(bars, fmt="%.1f", fontsize=7, padding=1)
    ax.set_xticks(
        list(xs),
        [f"{metrics.paper_label(lab)}\nn={n}" for lab, n in zip(labels, ns, strict=True)],
        fontsize=8,
    )
    ax.set_ylim(0, 118)
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("%")
    ax.axvline(len(LABEL_ORDER) - 0.5, color="#999", lw=0.8, ls=":")
    ax.legend(loc="upper left", ncols=2, fontsize=8, frameon=False)
    ax.set_title(title or "Success rate (SR) and path-length weighted SR (PL)", fontsize=10)
    return _save(plt, fig, ax, path)


def plot_errors(result: dict[str, Any], path: Path, title: str = "") -> Path:
    """Grouped bars: per type label, the failed episodes showing each kind of error (and all failed)."""
    plt = _pyplot()
    labels = [lab for lab in LABEL_ORDER if result["by_type"].get(lab, {}).get("n_failed")]
    colours = {"dependency": "#c0504d", "affordance": "#4f81bd", "inefficient": "#f0a030", "other": "#8a8a8a"}
    fig, ax = plt.subplots(figsize=(9, 3.6), dpi=110)
    width = 0.8 / (len(an.CATEGORIES) + 1)
    for k, key in enumerate(("n_failed", *an.CATEGORIES)):
        xs = [i - 0.4 + (k + 0.5) * width for i in range(len(labels))]
        ys = [result["by_type"][lab][key] for lab in labels]
        name = "failed episodes" if key == "n_failed" else an.CATEGORY_TITLES[key]
        ax.bar(xs, ys, width, label=name, color=colours.get(key, "#d9d9d9"), edgecolor="#555", linewidth=0.3)
    ax.set_xticks(range(len(labels)), [metrics.paper_label(lab) for lab in labels], fontsize=8)
    ax.set_ylabel("failed episodes")
    top = max((result["by_type"][lab]["n_failed"] for lab in labels), default=0)
    ax.set_ylim(0, top * 1.25 + 1)
    ax.legend(ncols=5, fontsize=7, frameon=False, loc="upper left")
    ax.set_title(title or "Error analysis: failed episodes showing each kind of error", fontsize=10)
    return _save(plt, fig, ax, path)


def step_outcome_counts(records: Sequence[EpisodeRecord]) -> dict[str, list[int]]:
    """Per planner-output index: how many were executed successfully, failed, invalid, or ``done``."""
    n = max((len(r.steps) for r in records), default=0)
    out = {k: [0] * n for k in ("success", "failed", "invalid", "done")}
    for r in records:
        for i, s in enumerate(r.steps):
            if metrics.is_done_step(s):
                out["done"][i] += 1
            elif metrics.is_invalid_step(s):
                out["invalid"][i] += 1
            elif s.success:
                out["success"][i] += 1
            else:
                out["failed"][i] += 1
    return out


def plot_step_outcomes(records: Sequence[EpisodeRecord], path: Path, title: str = "") -> Path:
    plt = _pyplot()
    counts = step_outcome_counts(records)
    n = len(counts["success"])
    fig, ax = plt.subplots(figsize=(9, 3.4), dpi=110)
    xs = list(range(1, n + 1))
    bottom = [0] * n
    colours = {"success": "#4c9a52", "failed": "#d0534b", "invalid": "#9b59b6", "done": "#8a8a8a"}
    for key, colour in colours.items():
        ax.bar(xs, counts[key], 0.8, bottom=bottom, label=key, color=colour)
        bottom = [b + c for b, c in zip(bottom, counts[key], strict=True)]
    ax.set_xlabel("planner output (step index)")
    ax.set_ylabel("episodes")
    ax.set_xlim(0.3, max(n, 1) + 0.7)
    ax.set_ylim(0, max(bottom, default=0) * 1.2 + 1)
    ax.legend(ncols=4, fontsize=8, frameon=False, loc="upper right")
    ax.set_title(title or "Step outcomes per step index", fontsize=10)
    return _save(plt, fig, ax, path)
