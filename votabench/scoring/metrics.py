"""SR and PL per task type and overall, in the paper's column layout.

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
    """SR/PL (percent) overall and per type label, with counts. Every one of the six labels is present
    (``n == 0`` and ``sr``/``pl`` None where the run has none of that type), in the paper's order."""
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
        "n_duplicate_records": n_dup,
        "pl_length": pl_length,
    }


# ---------------------------------------------------------------------------------------------- tables
def _fmt(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f}"


def _cells(summary: Mapping[str, Any]) -> list[str]:
    by_type = summary.get("by_type") or {}
    cells: list[str] = []
    for label in LABEL_ORDER:
        t = by_type.get(label) or {}
        cells += [_fmt(t.get("sr")), _fmt(t.get("pl"))]
    return [*cells, _fmt(summary.get("sr")), _fmt(summary.get("pl"))]


# One summary, or ``[(row name, summary), ...]`` for a table of several rows (the leaderboard).
Rows = Mapping[str, Any] | Sequence[tuple[str, Mapping[str, Any]]]


def _as_rows(rows: Rows, name: str) -> list[tuple[str, Any]]:
    if isinstance(rows, Mapping):
        return [(name, rows)]
    return list(rows)


def table_columns() -> list[str]:
    """Column headers in the paper's layout: ``<label> SR``, ``<label> PL`` for each type, then Overall."""
    return [f"{paper_label(lab)} {m}" for lab in (*LABEL_ORDER, OVERALL) for m in ("SR", "PL")]


def markdown_table(rows: Rows, name: str = "run", first_header: str = "") -> str:
    """A GitHub-markdown table in the paper's layout (one header line: ``<label> SR | <label> PL``)."""
    header = [first_header, *table_columns()]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|"]
    for row_name, summary in _as_rows(rows, name):
        lines.append("| " + " | ".join([row_name, *_cells(summary)]) + " |")
    return "\n".join(lines) + "\n"


def rich_table(rows: Rows, name: str = "run", title: str | None = None, layout: str = "auto") -> Any:
    """A rich renderable of the table. ``layout="paper"``: the paper's columns (type label over SR and
    PL, about 130 characters wide); ``"types"``: one row per type label, for narrow terminals; ``"auto"``
    picks the paper layout when the console is wide enough."""
    rows_ = _as_rows(rows, name)
    if layout == "paper":
        return _paper_table(rows_, title)
    if layout == "types":
        return _types_table(rows_, title)
    return _AutoTable(rows_, title)


def _paper_table(rows: list[tuple[str, Any]], title: str | None) -> Table:
    from rich import box
    from rich.table import Table

    table = Table(title=title, header_style="bold", box=box.SIMPLE_HEAD, pad_edge=False)
    table.add_column("", style="bold", no_wrap=True)
    for label in (*LABEL_ORDER, OVERALL):
        style = "bold" if label == OVERALL else None
        table.add_column(f"{paper_label(label)}\nSR", justify="right", style=style, no_wrap=True)
        table.add_column("\nPL", justify="right", style=style, no_wrap=True)
    for row_name, summary in rows:
        table.add_row(row_name, *_cells(summary))
    return table


def _types_table(rows: list[tuple[str, Any]], title: str | None) -> Table:
    from rich import box
    from rich.table import Table

    table = Table(title=title, header_style="bold", box=box.SIMPLE_HEAD)
    table.add_column("type", style="bold", no_wrap=True)
    for row_name, _ in rows:
        table.add_column(f"{row_name}\nSR", justify="right")
        table.add_column("\nPL", justify="right")
        table.add_column("\nn", justify="right", style="dim")
    for label in (*LABEL_ORDER, OVERALL):
        cells: list[str] = []
        for _, summary in rows:
            t = summary if label == OVERALL else (summary.get("by_type") or {}).get(label) or {}
            n = t.get("n_episodes", t.get("n", 0)) if label == OVERALL else t.get("n", 0)
            cells += [_fmt(t.get("sr")), _fmt(t.get("pl")), str(n)]
        table.add_row(paper_label(label), *cells, end_section=label == LABEL_ORDER[-1])
    return table


class _AutoTable:
    """Renders the paper layout when it fits the console, else one row per type."""

    def __init__(self, rows: list[tuple[str, Any]], title: str | None) -> None:
        self.rows, self.title = rows, title

    def __rich_console__(self, console: Any, options: Any) -> Any:
        from rich.measure import Measurement

        paper = _paper_table(self.rows, self.title)
        if Measurement.get(console, options.update(max_width=10_000), paper).maximum <= options.max_width:
            yield paper
        else:
            yield _types_table(self.rows, self.title)


def counts_line(summary: Mapping[str, Any]) -> str:
    """One line with the counts a reader checks first."""
    parts = [
        f"{summary.get('n_success', 0)}/{summary.get('n_episodes', 0)} episodes succeeded",
        plural(summary.get("n_invalid_outputs", 0), "invalid output"),
        plural(summary.get("n_crashed", 0), "crashed episode"),
    ]
    if summary.get("n_without_expert_length"):
        parts.append(f"{summary['n_without_expert_length']} without L* (left out of PL)")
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
