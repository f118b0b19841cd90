"""SR and PL per task type and overall, in the paper's column layout, and ALFRED's GC and PLW-GC.

Definitions (docs/metrics.md has the long version):

* **SR** = 100 · successes / episodes. Every recorded episode is in the denominator, crashed ones
  included (the reference evaluator silently dropped episodes whose first step raised; we do not).
  **sr_reference_compatible** is the SR the reference would print: the episodes it drops (records with
  ``dropped_by_reference``) are left out of numerator and denominator (``n_dropped_by_reference``).
* **PL** = 100 · mean over episodes of ``success · L* / max(L*, L)``, where ``L*`` is the expert plan
  length without ``done`` (the episode's ``expert_length``) and ``L`` is the number of executed
  non-``done`` planner outputs (invalid outputs count: the evaluator executes them and they fail).
  This is the per-episode form of the paper's ``PL = SR · L*/max(L*, L̂)``; the reference code does not
  compute PL at all (docs/metrics.md). Episodes without an ``L*`` (train split) are left out of PL
  only, and counted in ``n_without_expert_length``.
* **GC** (goal-condition success, ALFRED's) = 100 · mean over episodes of ``met / total``: the share of
  the episode's goal conditions (:mod:`votabench.world.goals`) that hold on its final state (a crashed
  episode meets none). **PLW-GC** = 100 · mean of ``GC_i · L* / max(L*, L)``, the PL weighting applied
  to GC. Records of a votabench that did not count conditions have none: they are left out of GC (never
  counted as 0) and counted in ``n_without_goal_conditions``.

Records are :class:`votabench.runs.records.EpisodeRecord` objects, read by their fields; a decoded JSON line
is turned into one by the run-directory loader (:func:`votabench.runs.rundir.record_from`), which alone
migrates older record versions.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from votabench.data.models import LABEL_ORDER, TYPE_LABELS
from votabench.runs.records import EpisodeRecord, StepRecord
from votabench.wording import plural

if TYPE_CHECKING:
    from rich.table import Table

OVERALL = "Overall"
PL_LENGTHS = ("executed", "outputs")  # the world's rule flag I.1 (``Rules.pl_length``)


def as_record(record: EpisodeRecord | Mapping[str, Any]) -> EpisodeRecord:
    """``record`` as an :class:`EpisodeRecord`: a decoded JSON line goes through the run-directory loader's
    migration and validation (:func:`votabench.runs.rundir.record_from`), never through guessed aliases."""
    from votabench.runs.rundir import record_from

    return record_from(record)


def paper_label(label: str) -> str:
    """``"Examine & Light"`` -> ``"Examine&Light"``, as the paper's table headers write it."""
    return label.replace(" & ", "&")


def type_label(record: EpisodeRecord) -> str:
    """The paper's column label of a record: its ``type_label``, else its ALFRED ``task_type`` mapped."""
    if record.type_label:
        return record.type_label
    return TYPE_LABELS.get(record.task_type, record.task_type)


def step_text(step: StepRecord) -> str:
    """The step text the session acted on ('' for an unusable output)."""
    return step.step


def is_done_step(step: StepRecord) -> bool:
    """A planner output that ended the episode (``done``; never executed)."""
    return step.kind == "done"


def is_invalid_step(step: StepRecord) -> bool:
    """A planner output that was invalid (unparsable, a policy error, no skill)."""
    return step.kind == "invalid"


def _check_pl_length(pl_length: str) -> None:
    if pl_length not in PL_LENGTHS:
        raise ValueError(f"pl_length must be one of {PL_LENGTHS}, not {pl_length!r}")


def path_length(record: EpisodeRecord, pl_length: str = "executed") -> int:
    """L: the record's executed non-``done`` planner outputs (``L``); with ``pl_length="outputs"`` (rule
    flag I.1) every planner output, ``done`` included (``n_outputs``)."""
    _check_pl_length(pl_length)
    return record.n_outputs if pl_length == "outputs" else record.L


def expert_length(record: EpisodeRecord) -> int | None:
    return record.expert_length


def episode_pl(record: EpisodeRecord, pl_length: str = "executed") -> float | None:
    """``success · L*/max(L*, L)`` in [0, 1]; None when the record has no L*."""
    l_star = record.expert_length
    if l_star is None:
        return None
    if not record.success:
        return 0.0
    denom = max(l_star, path_length(record, pl_length))
    return 1.0 if denom == 0 else l_star / denom


def episode_gc(record: EpisodeRecord) -> float | None:
    """``met / total`` of the record's goal conditions, in [0, 1]; None when the record has no counts."""
    met, total = record.goal_conditions_met, record.goal_conditions_total
    if met is None or total is None:
        return None
    return float(record.success) if total == 0 else met / total


def episode_plw_gc(record: EpisodeRecord, pl_length: str = "executed") -> float | None:
    """``GC · L*/max(L*, L)`` in [0, 1] (PL's weighting of GC); None without counts or without an L*."""
    gc, l_star = episode_gc(record), record.expert_length
    if gc is None or l_star is None:
        return None
    denom = max(l_star, path_length(record, pl_length))
    return gc if denom == 0 else gc * l_star / denom


def n_invalid_outputs(record: EpisodeRecord) -> int:
    return record.n_invalid


def is_dropped_by_reference(record: EpisodeRecord) -> bool:
    """An episode the reference evaluator would leave out of its results (its first step or its parser
    raised); the session marks it ``dropped_by_reference``."""
    return record.dropped_by_reference


def is_crashed(record: EpisodeRecord) -> bool:
    """An episode that ended on an exception (policy, backend or timeout) recorded in ``error``."""
    return bool(record.error)


@dataclass
class _Acc:
    pl_length: str = "executed"
    n: int = 0
    n_success: int = 0
    pl_sum: float = 0.0
    n_pl: int = 0
    n_invalid: int = 0
    n_crashed: int = 0
    steps: int = 0
    n_dropped: int = 0  # by the reference evaluator
    n_success_kept: int = 0  # successes among the episodes the reference keeps
    gc_sum: float = 0.0
    n_gc: int = 0  # episodes with goal-condition counts
    plw_gc_sum: float = 0.0
    n_plw_gc: int = 0

    def add(self, record: EpisodeRecord) -> None:
        self.n += 1
        success = record.success
        self.n_success += success
        if is_dropped_by_reference(record):
            self.n_dropped += 1
        else:
            self.n_success_kept += success
        pl = episode_pl(record, self.pl_length)
        if pl is not None:
            self.pl_sum += pl
            self.n_pl += 1
        gc = episode_gc(record)
        if gc is not None:
            self.gc_sum += gc
            self.n_gc += 1
        plw = episode_plw_gc(record, self.pl_length)
        if plw is not None:
            self.plw_gc_sum += plw
            self.n_plw_gc += 1
        self.n_invalid += n_invalid_outputs(record)
        self.n_crashed += is_crashed(record)
        self.steps += path_length(record, self.pl_length)

    def as_dict(self) -> dict[str, Any]:
        kept = self.n - self.n_dropped
        return {
            "n": self.n,
            "n_success": self.n_success,
            "sr": 100.0 * self.n_success / self.n if self.n else None,
            "pl": 100.0 * self.pl_sum / self.n_pl if self.n_pl else None,
            "n_invalid_outputs": self.n_invalid,
            "n_crashed": self.n_crashed,
            "mean_steps": self.steps / self.n if self.n else None,
            "sr_reference_compatible": 100.0 * self.n_success_kept / kept if kept else None,
            "n_dropped_by_reference": self.n_dropped,
            "gc": 100.0 * self.gc_sum / self.n_gc if self.n_gc else None,
            "plw_gc": 100.0 * self.plw_gc_sum / self.n_plw_gc if self.n_plw_gc else None,
        }


def dedupe(records: Iterable[EpisodeRecord | Mapping[str, Any]]) -> tuple[list[EpisodeRecord], int]:
    """Keep the last record of each episode id (a resumed run may repeat one), at the position of the
    first; also return how many records were dropped."""
    by_id: dict[str, EpisodeRecord] = {}
    total = 0
    for r in records:
        total += 1
        rec = as_record(r)
        by_id[rec.episode_id] = rec
    return list(by_id.values()), total - len(by_id)


def summarize(
    records: Iterable[EpisodeRecord | Mapping[str, Any]], pl_length: str = "executed"
) -> dict[str, Any]:
    """SR/PL and GC/PLW-GC (percent) overall and per type label, with counts. Every one of the six labels
    is present (``n == 0`` and the rates None where the run has none of that type), in the paper's order."""
    recs, n_dup = dedupe(records)
    _check_pl_length(pl_length)
    overall = _Acc(pl_length)
    per: dict[str, _Acc] = {label: _Acc(pl_length) for label in LABEL_ORDER}
    for r in recs:
        overall.add(r)
        per.setdefault(type_label(r), _Acc(pl_length)).add(r)
    o = overall.as_dict()
    return {
        "n_episodes": o["n"],
        "n_success": o["n_success"],
        "sr": o["sr"],
        "pl": o["pl"],
        "by_type": {label: acc.as_dict() for label, acc in per.items()},
        "n_invalid_outputs": o["n_invalid_outputs"],
        "n_crashed": o["n_crashed"],
        "mean_steps": o["mean_steps"],
        "sr_reference_compatible": o["sr_reference_compatible"],
        "n_dropped_by_reference": o["n_dropped_by_reference"],
        "n_without_expert_length": overall.n - overall.n_pl,
        "gc": o["gc"],
        "plw_gc": o["plw_gc"],
        "n_without_goal_conditions": overall.n - overall.n_gc,
        "n_duplicate_records": n_dup,
        "pl_length": pl_length,
    }


# ---------------------------------------------------------------------------------------------- tables
def _fmt(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f}"


# The measures a table can show, by header, and the summary key of each.
MEASURE_KEYS = {"SR": "sr", "PL": "pl", "GC": "gc", "PLW-GC": "plw_gc"}
PAPER_MEASURES = ("SR", "PL")  # the D²PO paper's tables
ALL_MEASURES = ("SR", "PL", "GC", "PLW-GC")


def _cells(summary: Mapping[str, Any], measures: Sequence[str] = PAPER_MEASURES) -> list[str]:
    by_type = summary.get("by_type") or {}
    keys = [MEASURE_KEYS[m] for m in measures]
    cells: list[str] = []
    for label in LABEL_ORDER:
        t = by_type.get(label) or {}
        cells += [_fmt(t.get(k)) for k in keys]
    return [*cells, *(_fmt(summary.get(k)) for k in keys)]


# One summary, or ``[(row name, summary), ...]`` for a table of several rows (the leaderboard).
Rows = Mapping[str, Any] | Sequence[tuple[str, Mapping[str, Any]]]


def _as_rows(rows: Rows, name: str) -> list[tuple[str, Any]]:
    if isinstance(rows, Mapping):
        return [(name, rows)]
    return list(rows)


def has_gc(summary: Mapping[str, Any]) -> bool:
    """Whether a summary has a GC anywhere (runs recorded before votabench counted conditions have none)."""
    by_type = summary.get("by_type") or {}
    return summary.get("gc") is not None or any((t or {}).get("gc") is not None for t in by_type.values())


def table_measures(rows: Rows, name: str = "run") -> tuple[str, ...]:
    """SR and PL, with GC and PLW-GC where some row has them."""
    return ALL_MEASURES if any(has_gc(s) for _, s in _as_rows(rows, name)) else PAPER_MEASURES


def _measures(rows: list[tuple[str, Any]], measures: Sequence[str] | None) -> tuple[str, ...]:
    if measures is None:
        return table_measures(rows)
    unknown = [m for m in measures if m not in MEASURE_KEYS]
    if unknown:
        raise ValueError(f"unknown measures {unknown}; the measures are {list(MEASURE_KEYS)}")
    return tuple(measures)


def table_columns(measures: Sequence[str] = PAPER_MEASURES) -> list[str]:
    """Column headers in the paper's layout: ``<label> SR``, ``<label> PL`` (and the other ``measures``)
    for each type, then Overall."""
    return [f"{paper_label(lab)} {m}" for lab in (*LABEL_ORDER, OVERALL) for m in measures]


def markdown_table(
    rows: Rows, name: str = "run", first_header: str = "", measures: Sequence[str] | None = None
) -> str:
    """A GitHub-markdown table in the paper's layout (one header line: ``<label> SR | <label> PL``).
    ``measures`` (of :data:`MEASURE_KEYS`) default to SR and PL, with GC and PLW-GC where a row has them."""
    rows_ = _as_rows(rows, name)
    shown = _measures(rows_, measures)
    header = [first_header, *table_columns(shown)]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|"]
    for row_name, summary in rows_:
        lines.append("| " + " | ".join([row_name, *_cells(summary, shown)]) + " |")
    return "\n".join(lines) + "\n"


def rich_table(
    rows: Rows,
    name: str = "run",
    title: str | None = None,
    layout: str = "auto",
    measures: Sequence[str] | None = None,
) -> Any:
    """A rich renderable of the table. ``layout="paper"``: the paper's columns (type label over SR and
    PL, about 130 characters wide; twice that with GC and PLW-GC); ``"types"``: one row per type label,
    for narrow terminals; ``"auto"`` picks the paper layout when the console is wide enough.
    ``measures`` as for :func:`markdown_table`."""
    rows_ = _as_rows(rows, name)
    shown = _measures(rows_, measures)
    if layout == "paper":
        return _paper_table(rows_, title, shown)
    if layout == "types":
        return _types_table(rows_, title, shown)
    return _AutoTable(rows_, title, shown)


def _paper_table(rows: list[tuple[str, Any]], title: str | None, measures: Sequence[str]) -> Table:
    from rich import box
    from rich.table import Table

    table = Table(title=title, header_style="bold", box=box.SIMPLE_HEAD, pad_edge=False)
    table.add_column("", style="bold", no_wrap=True)
    for label in (*LABEL_ORDER, OVERALL):
        style = "bold" if label == OVERALL else None
        for i, m in enumerate(measures):
            head = f"{paper_label(label)}\n{m}" if i == 0 else f"\n{m}"
            table.add_column(head, justify="right", style=style, no_wrap=True)
    for row_name, summary in rows:
        table.add_row(row_name, *_cells(summary, measures))
    return table


def _types_table(rows: list[tuple[str, Any]], title: str | None, measures: Sequence[str]) -> Table:
    from rich import box
    from rich.table import Table

    table = Table(title=title, header_style="bold", box=box.SIMPLE_HEAD)
    table.add_column("type", style="bold", no_wrap=True)
    for row_name, _ in rows:
        for i, m in enumerate(measures):
            table.add_column(f"{row_name}\n{m}" if i == 0 else f"\n{m}", justify="right")
        table.add_column("\nn", justify="right", style="dim")
    keys = [MEASURE_KEYS[m] for m in measures]
    for label in (*LABEL_ORDER, OVERALL):
        cells: list[str] = []
        for _, summary in rows:
            t = summary if label == OVERALL else (summary.get("by_type") or {}).get(label) or {}
            n = t.get("n_episodes", t.get("n", 0)) if label == OVERALL else t.get("n", 0)
            cells += [*(_fmt(t.get(k)) for k in keys), str(n)]
        table.add_row(paper_label(label), *cells, end_section=label == LABEL_ORDER[-1])
    return table


class _AutoTable:
    """Renders the paper layout when it fits the console, else one row per type; when that is still too
    wide (several runs, each with GC and PLW-GC), one such table per run, so no run's numbers or name are
    cut short."""

    def __init__(self, rows: list[tuple[str, Any]], title: str | None, measures: Sequence[str]) -> None:
        self.rows, self.title, self.measures = rows, title, measures

    def __rich_console__(self, console: Any, options: Any) -> Any:
        from rich.measure import Measurement

        def fits(table: Table) -> bool:
            width = Measurement.get(console, options.update(max_width=10_000), table).maximum
            return bool(width <= options.max_width)

        paper = _paper_table(self.rows, self.title, self.measures)
        types = _types_table(self.rows, self.title, self.measures)
        if fits(paper):
            yield paper
        elif fits(types) or len(self.rows) == 1:
            yield types
        else:
            for i, row in enumerate(self.rows):
                yield _types_table(
                    [row], f"{self.title}: {row[0]}" if self.title and i == 0 else row[0], self.measures
                )


def counts_line(summary: Mapping[str, Any]) -> str:
    """One line with the counts a reader checks first."""
    parts = [
        f"{summary.get('n_success', 0)}/{summary.get('n_episodes', 0)} episodes succeeded",
        plural(summary.get("n_invalid_outputs", 0), "invalid output"),
        plural(summary.get("n_crashed", 0), "crashed episode"),
    ]
    if summary.get("n_without_expert_length"):
        parts.append(f"{summary['n_without_expert_length']} without L* (left out of PL)")
    n_no_gc = summary.get("n_without_goal_conditions")
    if n_no_gc and summary.get("gc") is not None:  # a run with none has no GC at all: nothing to explain
        parts.append(
            f"{n_no_gc} without goal-condition counts (left out of GC; recorded by an older votabench)"
        )
    if summary.get("n_dropped_by_reference"):
        n_drop = summary["n_dropped_by_reference"]
        kept = summary.get("n_episodes", 0) - n_drop
        if kept > 0:
            parts.append(
                f"{plural(n_drop, 'episode')} the reference evaluator would leave out of its results; "
                f"SR over the other {kept}: {_fmt(summary.get('sr_reference_compatible'))}"
            )
        else:
            every = "the one episode" if n_drop == 1 else f"all {n_drop} episodes"
            parts.append(f"{every} would be left out of the reference evaluator's results (no SR to compare)")
    if summary.get("n_duplicate_records"):
        parts.append(f"{plural(summary['n_duplicate_records'], 'duplicate record')} ignored")
    return ", ".join(parts)
