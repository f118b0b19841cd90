"""``votabench report``: a markdown report with plots for one run directory.

Reads ``manifest.json`` and ``episodes.jsonl`` (a truncated last line from a killed run is skipped and
counted, never fatal), recomputes the metrics and the error analysis from the records, and writes:

* ``report.md``: the SR/PL table in the paper's layout, counts, end reasons, the error table, the most
  common error reasons, and the worst and a typical failure with their steps;
* ``sr_pl.png``: SR and PL per task type; ``step_outcomes.png``: per step index, how many outputs
  succeeded, failed, were invalid or ``done``;
* ``trajectories/<episode>.png``: a strip of the rendered observation after every step, made by
  re-executing the recorded steps on the symbolic backend (same episode, seed and rules).

matplotlib comes with the ``plots`` extra and is imported only here, lazily.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from votabench import analysis as an
from votabench import metrics
from votabench.compare import wilson_markdown
from votabench.data.models import LABEL_ORDER
from votabench.errors import VotabenchError

if TYPE_CHECKING:
    from PIL.Image import Image


class ReportError(VotabenchError):
    """The run directory cannot be reported on (missing, unreadable); the message says why."""


@dataclass
class Run:
    path: Path
    manifest: dict[str, Any]
    records: list[dict[str, Any]]
    bad_lines: list[int] = field(default_factory=list)  # 1-based numbers of lines that are not records
    outside: list[str] = field(default_factory=list)  # recorded ids that are not in the run's selection

    @property
    def n_selected(self) -> int | None:
        """How many episodes the run set out to do (None when the manifest does not say)."""
        ids = self.manifest.get("episode_ids")
        return len(ids) if isinstance(ids, list) else None

    @property
    def partial(self) -> bool:
        """The run recorded fewer episodes than it selected (interrupted, or still running)."""
        n = self.n_selected
        return n is not None and len(self.records) < n


def load_run(run_dir: Path) -> Run:
    """Read a run directory; corrupt or truncated lines of ``episodes.jsonl`` are skipped and listed."""
    run_dir = Path(run_dir)
    episodes = run_dir / "episodes.jsonl"
    if not run_dir.is_dir():
        raise ReportError(f"{run_dir} is not a directory (expected a run directory from `votabench eval`)")
    if not episodes.is_file():
        raise ReportError(f"{episodes} not found: is {run_dir} a run directory from `votabench eval`?")
    manifest: dict[str, Any] = {}
    mpath = run_dir / "manifest.json"
    if mpath.is_file():
        try:
            manifest = json.loads(mpath.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ReportError(f"{mpath} is not valid JSON ({e})") from None
    from pydantic import ValidationError

    from votabench.records import EpisodeRecord

    by_id: dict[str, dict[str, Any]] = {}
    bad: list[int] = []
    with episodes.open("rb") as f:
        for n, raw in enumerate(f, 1):
            if not raw.strip():
                continue
            try:
                rec = json.loads(raw)
                EpisodeRecord.model_validate(rec)  # a line like {"episode_id": "x"} is not an episode
            except (json.JSONDecodeError, UnicodeDecodeError, ValidationError):
                bad.append(n)
                continue
            by_id[rec["episode_id"]] = rec  # a repeated id counts once (the last record)
    selected = manifest.get("episode_ids")
    keep = set(selected) if isinstance(selected, list) else None
    records = [r for eid, r in by_id.items() if keep is None or eid in keep]
    outside = [eid for eid in by_id if keep is not None and eid not in keep]
    return Run(run_dir, manifest, records, bad, outside)


# ------------------------------------------------------------------------------------------- plots
def _pyplot():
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
    ax.spines[["top", "right"]].set_visible(False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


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
    ax.spines[["top", "right"]].set_visible(False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def step_outcome_counts(records: Sequence[Any]) -> dict[str, list[int]]:
    """Per planner-output index: how many were executed successfully, failed, invalid, or ``done``."""
    n = max((len(metrics.field_of(r, "steps", default=[]) or []) for r in records), default=0)
    out = {k: [0] * n for k in ("success", "failed", "invalid", "done")}
    for r in records:
        for i, s in enumerate(metrics.field_of(r, "steps", default=[]) or []):
            if metrics.is_done_step(s):
                out["done"][i] += 1
            elif metrics.is_invalid_step(s):
                out["invalid"][i] += 1
            elif bool(metrics.field_of(s, "success", default=False)):
                out["success"][i] += 1
            else:
                out["failed"][i] += 1
    return out


def plot_step_outcomes(records: Sequence[Any], path: Path, title: str = "") -> Path:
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
    ax.spines[["top", "right"]].set_visible(False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------ trajectories
def replay_frames(
    record: dict[str, Any], manifest: dict[str, Any], size: tuple[int, int] = (256, 256)
) -> list[tuple[Image, str, str, bool]]:
    """Re-execute the recorded steps on the symbolic backend; one rendered frame per planner output
    (the start included), with the step text, its recorded feedback and whether re-execution agreed."""
    from votabench.backends.symbolic import SymbolicBackend
    from votabench.data import get_episode
    from votabench.world.render import draw_view, render_observation, view_of

    episode = get_episode(record["episode_id"], record.get("split") or manifest.get("split"))
    backend = SymbolicBackend(rules=manifest.get("rules", "reference"), observation="none")
    backend.reset(episode, int(record.get("seed", manifest.get("seed", 0)) or 0))
    frames = [(render_observation(backend.state, None, size=size, step_index=0), "start", "", True)]

    def done_frame(index: int) -> Image:  # `done` is never executed: a neutral banner, not the last result
        view = dataclasses.replace(view_of(backend.state, "done", index), last_success=None)
        return draw_view(view, size)

    for i, step in enumerate(record.get("steps") or []):
        text = metrics.step_text(step)
        feedback = str(step.get("feedback", "")) if isinstance(step, dict) else ""
        if metrics.is_invalid_step(step):
            feedback = "invalid output" + (
                f" (stale feedback: {feedback.strip()})" if feedback.strip() else ""
            )
        if metrics.is_done_step(step):
            frames.append((done_frame(i + 1), "done", feedback, True))
            continue
        res = backend.step(text)
        recorded = step.get("success") if isinstance(step, dict) else None
        agreed = recorded is None or bool(recorded) == bool(res.success) or metrics.is_invalid_step(step)
        shown = text if text.strip() else "(invalid output)"
        frames.append(
            (render_observation(backend.state, shown, size=size, step_index=i + 1), shown, feedback, agreed)
        )
    return frames


def trajectory_strip(
    record: dict[str, Any], manifest: dict[str, Any], path: Path, per_row: int = 6
) -> tuple[Path, int]:
    """A grid of the frames with each step's feedback under it; returns the path and how many
    re-executed steps disagreed with the record (0 for a faithful replay)."""
    from PIL import Image, ImageDraw

    from votabench.world.render import default_font, fit_text

    frames = replay_frames(record, manifest)
    fw, fh = frames[0][0].size
    cap_h, head_h, gap = 34, 44, 6
    rows = -(-len(frames) // per_row)
    cols = min(per_row, len(frames))
    width = cols * fw + (cols + 1) * gap
    sheet = Image.new("RGB", (width, head_h + rows * (fh + cap_h + gap) + gap), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    f_head, f_cap = default_font(15), default_font(11)
    ok = bool(record.get("success"))
    head = f"{record['episode_id']}  [{record.get('type_label', '')}]  {'SUCCESS' if ok else 'FAILED'}"
    draw.text(
        (gap, 4),
        fit_text(draw, head, f_head, width - 2 * gap),
        fill=(30, 120, 40) if ok else (190, 40, 40),
        font=f_head,
    )
    instr = _instruction(record)
    if instr:
        draw.text(
            (gap, 24), fit_text(draw, "goal: " + instr, f_cap, width - 2 * gap), fill=(70, 70, 70), font=f_cap
        )
    disagreements = 0
    for k, (img, _shown, feedback, agreed) in enumerate(frames):
        r, c = divmod(k, per_row)
        x = gap + c * (fw + gap)
        y = head_h + r * (fh + cap_h + gap)
        sheet.paste(img, (x, y))
        colour = (
            (120, 120, 120)
            if not feedback
            else (40, 120, 50)
            if feedback.startswith("success")
            else (190, 40, 40)
        )
        cap = feedback.strip() or ("" if k == 0 else "(no feedback)")
        if not agreed:
            disagreements += 1
            cap = "(re-execution differs) recorded: " + cap
            colour = (200, 120, 0)
        for j, line in enumerate(_wrap(draw, cap, f_cap, fw, 2)):
            draw.text((x, y + fh + 3 + j * 14), line, fill=colour, font=f_cap)
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)
    return path, disagreements


def _wrap(draw: Any, text: str, font: Any, width: int, max_lines: int) -> list[str]:
    from votabench.world.render import fit_text

    words, lines, cur = text.split(), [], ""
    for w in words:
        trial = f"{cur} {w}".strip()
        if draw.textlength(trial, font=font) <= width or not cur:
            cur = trial
        else:
            lines.append(cur)
            cur = w
    if cur:
        lines.append(cur)
    if len(lines) > max_lines:
        lines = [*lines[: max_lines - 1], fit_text(draw, " ".join(lines[max_lines - 1 :]), font, width)]
    return lines


# ---------------------------------------------------------------------------------------- markdown
def pick_failures(
    ep_analyses: Sequence[dict[str, Any]], records: dict[str, Any], k: int
) -> list[tuple[str, str]]:
    """``k`` failed episodes to show: the worst (most errors, then longest), a typical one (the most
    common set of error kinds, median length), then more of the worst, of other task types first.
    Returns (why chosen, id) pairs."""
    if not ep_analyses or k <= 0:
        return []

    def steps(a: dict[str, Any]) -> int:
        return len(records[a["episode_id"]].get("steps") or [])

    worst = sorted(ep_analyses, key=lambda a: (-len(a["errors"]), -steps(a), a["episode_id"]))
    chosen: list[tuple[str, str]] = [("worst", worst[0]["episode_id"])]
    common = Counter(tuple(a["categories"]) for a in ep_analyses).most_common(1)[0][0]
    typical = sorted(
        (a for a in ep_analyses if tuple(a["categories"]) == common),
        key=lambda a: (steps(a), a["episode_id"]),
    )
    # the median of the typical ones, or the nearest to it that is not already shown as the worst
    centre = len(typical) // 2
    by_closeness = sorted(range(len(typical)), key=lambda i: (abs(i - centre), i))
    mid = next(
        (typical[i]["episode_id"] for i in by_closeness if typical[i]["episode_id"] != chosen[0][1]), None
    )
    if mid is not None and len(chosen) < k:
        chosen.append(("typical (" + ", ".join(common) + ")", mid))
    # more of the worst, first from task types not shown yet
    types = {records[eid].get("type_label") for _, eid in chosen}
    for new_type_only in (True, False):
        for a in worst:
            if len(chosen) >= k:
                return chosen
            if a["episode_id"] in {c[1] for c in chosen} or (new_type_only and a["type_label"] in types):
                continue
            chosen.append(("worst", a["episode_id"]))
            types.add(a["type_label"])
    return chosen


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _steps_table(record: dict[str, Any], ea: dict[str, Any] | None) -> str:
    by_index = {}
    for e in (ea or {}).get("errors", []):
        by_index.setdefault(e["index"], []).append(f"{e['category']}: {e['reason']}")
    lines = ["| # | step | feedback | error analysis |", "|---:|:---|:---|:---|"]
    for i, s in enumerate(record.get("steps") or []):
        text = metrics.step_text(s) or "(invalid output)"
        fb = str(s.get("feedback", "")) if isinstance(s, dict) else ""
        if metrics.is_done_step(s):
            fb = "(ends the episode)"
        elif metrics.is_invalid_step(s):
            fb = f"invalid output; the next prompt repeats: {fb.strip()}" if fb.strip() else "invalid output"
        errs = _md_escape("; ".join(by_index.get(i, [])))
        lines.append(f"| {i + 1} | `{_md_escape(text)}` | {_md_escape(fb.strip())} | {errs} |")
    episode_level = by_index.get(-1, [])
    if episode_level:
        lines.append(f"| – | | | {_md_escape('; '.join(episode_level))} |")
    return "\n".join(lines)


@dataclass
class ReportResult:
    name: str  # the run's policy (the table's row name)
    out_dir: Path
    markdown: Path
    plots: list[Path]
    trajectories: list[Path]
    summary: dict[str, Any]
    analysis: dict[str, Any]
    warnings: list[str]


def build_report(
    run_dir: Path,
    out_dir: Path | None = None,
    *,
    n_trajectories: int = 4,
    plots: bool = True,
    progress: Any = None,
) -> ReportResult:
    """Write the report of ``run_dir`` into ``out_dir`` (default ``<run_dir>/report``)."""
    run = load_run(run_dir)
    out = Path(out_dir) if out_dir is not None else run.path / "report"
    out.mkdir(parents=True, exist_ok=True)
    warnings: list[str] = []
    if run.partial:
        warnings.append(f"partial run: {partial_note(run)}")
    if run.bad_lines:
        warnings.append(
            f"skipped {len(run.bad_lines)} unreadable line(s) of episodes.jsonl (not episode records): "
            f"{run.bad_lines[:10]}"
        )
    if run.outside:
        warnings.append(
            f"skipped {len(run.outside)} record(s) of episodes the run did not select "
            f"(e.g. {run.outside[0]!r})"
        )
    if not run.records:
        warnings.append("the run has no finished episodes yet")
    summary = metrics.summarize(run.records)
    if run.n_selected is not None:
        summary |= {"n_selected": run.n_selected, "n_recorded": len(run.records), "complete": not run.partial}
    result = an.analyze(run.records)
    by_id = {r["episode_id"]: r for r in run.records}
    ea_by_id = {a["episode_id"]: a for a in result["episodes"]}

    plot_paths: list[Path] = []
    if plots and run.records:
        name = run.manifest.get("policy", run.path.name)
        plot_paths.append(plot_sr_pl(summary, out / "sr_pl.png", title=f"{name}: SR and PL per task type"))
        plot_paths.append(
            plot_step_outcomes(run.records, out / "step_outcomes.png", title=f"{name}: step outcomes")
        )
        if result["n_failed"]:
            plot_paths.append(plot_errors(result, out / "errors.png", title=f"{name}: error analysis"))

    chosen = pick_failures(result["episodes"], by_id, n_trajectories)
    traj: dict[str, Path] = {}
    if n_trajectories > 0:
        # with room left, one typical success too: the median L among the successes
        successes = sorted(
            (r for r in run.records if r.get("success")),
            key=lambda r: (metrics.path_length(r), r["episode_id"]),
        )
        typical_success = [successes[len(successes) // 2]["episode_id"]] if successes else []
        shown = [eid for _, eid in chosen] + (typical_success if len(chosen) < n_trajectories else [])
        for eid in shown:
            try:
                p, differs = trajectory_strip(
                    by_id[eid], run.manifest, out / "trajectories" / f"{_safe(eid)}.png"
                )
            except (VotabenchError, ImportError, KeyError, ValueError) as e:
                warnings.append(f"no trajectory strip for {eid}: {e}")
                continue
            if differs:
                warnings.append(
                    f"{eid}: {differs} re-executed step(s) differ from the record (backend or rules differ?)"
                )
            traj[eid] = p
            if progress is not None:
                progress()

    md = _markdown(run, summary, result, chosen, by_id, ea_by_id, plot_paths, traj, out, warnings)
    md_path = out / "report.md"
    md_path.write_text(md)
    (out / "analysis.json").write_text(json.dumps({"summary": summary, "analysis": result}, indent=1) + "\n")
    return ReportResult(
        str(run.manifest.get("policy", run.path.name)),
        out,
        md_path,
        plot_paths,
        list(traj.values()),
        summary,
        result,
        warnings,
    )


def partial_note(run: Run) -> str:
    return (
        f"{len(run.records)} of {run.n_selected} selected episodes are recorded, and the "
        f"scores cover only those (finish it with `votabench eval ... --resume --out {run.path}`)"
    )


def _instruction(record: dict[str, Any]) -> str:
    """The episode's instruction: from the record if it has one, else from the episode data."""
    if record.get("instruction"):
        return str(record["instruction"])
    try:
        from votabench.data import get_episode

        return get_episode(record["episode_id"], record.get("split")).instruction
    except (VotabenchError, KeyError, ValueError):
        return ""


def _safe(eid: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in eid)


def _rel(p: Path, base: Path) -> str:
    try:
        return p.relative_to(base).as_posix()
    except ValueError:
        return p.as_posix()


def _markdown(
    run: Run,
    summary: dict[str, Any],
    result: dict[str, Any],
    chosen: list[tuple[str, str]],
    by_id: dict[str, Any],
    ea_by_id: dict[str, Any],
    plot_paths: list[Path],
    traj: dict[str, Path],
    out: Path,
    warnings: list[str],
) -> str:
    m = run.manifest
    lines = [f"# votabench report: `{run.path.name}`", ""]
    if run.partial:
        lines += [f"> **Partial run**: {_md_escape(partial_note(run))}.", ""]
    meta = [
        ("policy", m.get("policy")),
        ("split", m.get("split")),
        ("backend", m.get("backend")),
        ("rules", m.get("rules")),
        ("observation", m.get("observation")),
        ("seed", m.get("seed")),
        ("created", m.get("created_at")),
        ("git commit", m.get("git_commit")),
    ]
    lines += [" · ".join(f"**{k}** {v}" for k, v in meta if v not in (None, "")), ""]
    lines += [
        "## Results",
        "",
        metrics.markdown_table([(str(m.get("policy", "run")), summary)]),
        wilson_markdown(summary),
        metrics.counts_line(summary) + ".",
        "",
    ]
    lines += [
        "SR: share of episodes whose final state meets the goal. PL: mean of success·L*/max(L*, L), "
        "with L the executed non-`done` steps. The interval beside each SR is its 95% Wilson interval; "
        "compare two runs with `votabench compare` (docs/metrics.md).",
        "",
    ]
    if "sr_reference_compatible" in summary:
        ref_sr = summary["sr_reference_compatible"]
        lines += [
            f"Reference-compatible SR: {'–' if ref_sr is None else f'{ref_sr:.2f}'} (the "
            f"{summary.get('n_dropped_by_reference', 0)} episodes that the reference evaluator drops from "
            "its results left out; the SR above counts them as failures).",
            "",
        ]
    ends = Counter(str(r.get("end_reason", "unknown")) for r in run.records)
    if ends:
        lines += [
            "| end reason | episodes |",
            "|:---|---:|",
            *[f"| {k} | {v} |" for k, v in ends.most_common()],
            "",
        ]
    for p in plot_paths:
        if p.stem != "errors":
            lines += [f"![{p.stem}]({_rel(p, out)})", ""]

    lines += [
        "## Error analysis",
        "",
        f"{result['n_failed']} failed episodes. Each row counts the failed episodes that show that kind of "
        "error at least once (one episode may show several, as in the paper's table); the steps column "
        "counts the erroneous steps.",
        "",
    ]
    lines += ["| | episodes | steps |", "|:---|---:|---:|"]
    for c in an.CATEGORIES:
        lines.append(f"| {an.CATEGORY_TITLES[c]} | {result['episodes_with'][c]} | {result['steps'][c]} |")
    lines.append("")
    present = [lab for lab, v in result["by_type"].items() if v["n_failed"]]
    if present:
        lines += [
            "| type | failed | " + " | ".join(an.CATEGORY_TITLES[c] for c in an.CATEGORIES) + " |",
            "|:---|---:|" + "---:|" * len(an.CATEGORIES),
        ]
        for lab in present:
            v = result["by_type"][lab]
            lines.append(
                f"| {lab} | {v['n_failed']} | " + " | ".join(str(v[c]) for c in an.CATEGORIES) + " |"
            )
        lines.append("")
    lines += [f"![errors]({_rel(p, out)})\n" for p in plot_paths if p.stem == "errors"]
    if result["n_failed"]:
        lines += ["Most common reasons (object names replaced by X):", ""]
    for c in an.CATEGORIES:
        top = result["top_reasons"][c][:5]
        if top:
            lines.append(
                f"- **{an.CATEGORY_TITLES[c]}**: " + "; ".join(f"{_md_escape(r)} ({n})" for r, n in top)
            )
    lines.append("")

    if chosen or traj:
        lines += ["## Trajectories", ""]
    shown_ids = [eid for _, eid in chosen] + [eid for eid in traj if eid not in {c[1] for c in chosen}]
    why = dict((eid, w) for w, eid in chosen)
    for eid in shown_ids:
        rec = by_id[eid]
        status = "success" if rec.get("success") else "failure"
        lines += [
            f"### {why.get(eid, 'a typical success')}: `{eid}` ({rec.get('type_label', '')}, {status})",
            "",
        ]
        if instr := _instruction(rec):
            lines += [f"Goal: *{_md_escape(instr)}*", ""]
        facts = [
            f"L={metrics.path_length(rec)}",
            f"L*={rec.get('expert_length')}",
            f"end: {rec.get('end_reason', '?')}",
        ]
        if rec.get("goal_failures"):
            facts.append("goal failures: " + _md_escape("; ".join(map(str, rec["goal_failures"]))))
        if rec.get("error"):
            facts.append("error: " + _md_escape(str(rec["error"]).splitlines()[0][:200]))
        lines += [" · ".join(facts), "", _steps_table(rec, ea_by_id.get(eid)), ""]
        if eid in traj:
            lines += [f"![trajectory {eid}]({_rel(traj[eid], out)})", ""]
    if warnings:
        lines += ["## Warnings", "", *[f"- {_md_escape(w)}" for w in warnings], ""]
    median = statistics.median([metrics.path_length(r) for r in run.records]) if run.records else 0
    lines += [f"Median steps (L) per episode: {median}."]
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------------------------------- comparison
def _row_names(results: Sequence[ReportResult], run_dirs: Sequence[Path]) -> list[str]:
    """Policy names as row names; the run directory's name where two runs share a policy."""
    names = [r.name for r in results]
    return [n if names.count(n) == 1 else Path(d).name for n, d in zip(names, run_dirs, strict=True)]


def build_comparison(
    run_dirs: Sequence[Path], out_dir: Path, *, n_trajectories: int = 4, plots: bool = True
) -> tuple[Path, list[ReportResult]]:
    """One report per run (``out_dir/<run name>/``) and ``out_dir/comparison.md``: the SR/PL table with
    one row per run and the error table with one column per run, as the paper compares methods."""
    out_dir = Path(out_dir)
    results = [
        build_report(d, out_dir / _safe(Path(d).name), n_trajectories=n_trajectories, plots=plots)
        for d in run_dirs
    ]
    names = _row_names(results, run_dirs)
    splits = sorted({str(load_run(d).manifest.get("split", "?")) for d in run_dirs})
    lines = [f"# votabench comparison: {len(results)} runs", ""]
    if len(splits) > 1:
        lines += [f"**Warning**: the runs are on different splits ({', '.join(splits)}).", ""]
    lines += [
        metrics.markdown_table(
            list(zip(names, (r.summary for r in results), strict=True)), first_header="Method"
        )
    ]
    lines += [
        "| run | episodes | succeeded | invalid outputs | crashed | report |",
        "|:---|---:|---:|---:|---:|:---|",
    ]
    for name, r in zip(names, results, strict=True):
        s = r.summary
        rel = _rel(r.markdown, out_dir)
        counts = [s["n_episodes"], s["n_success"], s["n_invalid_outputs"], s["n_crashed"]]
        lines.append(f"| {name} | " + " | ".join(map(str, counts)) + f" | [{rel}]({rel}) |")
    lines += [
        "",
        "## Error analysis",
        "",
        "Failed episodes showing each kind of error (one episode may show several):",
        "",
    ]
    lines += [an.markdown_error_table(list(zip(names, (r.analysis for r in results), strict=True)))]
    path = out_dir / "comparison.md"
    path.write_text("\n".join(lines))
    return path, results
