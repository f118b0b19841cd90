"""The report's markdown: the results and error tables, and the chosen trajectories with their steps."""

from __future__ import annotations

import statistics
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from votabench.report.run import Run, partial_note
from votabench.report.trajectories import instruction
from votabench.runs.records import EpisodeRecord
from votabench.scoring import analysis as an
from votabench.scoring import metrics
from votabench.scoring.compare import wilson_markdown
from votabench.scoring.usage import usage_markdown


def pick_failures(
    ep_analyses: Sequence[dict[str, Any]], records: dict[str, EpisodeRecord], k: int
) -> list[tuple[str, str]]:
    """``k`` failed episodes to show: the worst (most errors, then longest), a typical one (the most
    common set of error kinds, median length), then more of the worst, of other task types first.
    Returns (why chosen, id) pairs."""
    if not ep_analyses or k <= 0:
        return []

    def steps(a: dict[str, Any]) -> int:
        return len(records[a["episode_id"]].steps)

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
    types = {records[eid].type_label for _, eid in chosen}
    for new_type_only in (True, False):
        for a in worst:
            if len(chosen) >= k:
                return chosen
            if a["episode_id"] in {c[1] for c in chosen} or (new_type_only and a["type_label"] in types):
                continue
            chosen.append(("worst", a["episode_id"]))
            types.add(a["type_label"])
    return chosen


def md_escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _steps_table(record: EpisodeRecord, ea: dict[str, Any] | None) -> str:
    by_index: dict[int, list[str]] = {}
    for e in (ea or {}).get("errors", []):
        by_index.setdefault(e["index"], []).append(f"{e['category']}: {e['reason']}")
    lines = ["| # | step | feedback | error analysis |", "|---:|:---|:---|:---|"]
    for i, s in enumerate(record.steps):
        text = metrics.step_text(s) or "(invalid output)"
        fb = s.feedback
        if metrics.is_done_step(s):
            fb = "(ends the episode)"
        elif metrics.is_invalid_step(s):
            fb = f"invalid output; the next prompt repeats: {fb.strip()}" if fb.strip() else "invalid output"
        errs = md_escape("; ".join(by_index.get(i, [])))
        lines.append(f"| {i + 1} | `{md_escape(text)}` | {md_escape(fb.strip())} | {errs} |")
    episode_level = by_index.get(-1, [])
    if episode_level:
        lines.append(f"| – | | | {md_escape('; '.join(episode_level))} |")
    return "\n".join(lines)


def safe_name(eid: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in eid)


def rel(p: Path, base: Path) -> str:
    try:
        return p.relative_to(base).as_posix()
    except ValueError:
        return p.as_posix()


def render(
    run: Run,
    summary: dict[str, Any],
    result: dict[str, Any],
    chosen: list[tuple[str, str]],
    by_id: dict[str, EpisodeRecord],
    ea_by_id: dict[str, Any],
    plot_paths: list[Path],
    traj: dict[str, Path],
    out: Path,
    warnings: list[str],
) -> str:
    m = run.manifest
    lines = [f"# votabench report: `{run.path.name}`", ""]
    if run.partial:
        lines += [f"> **Partial run**: {md_escape(partial_note(run))}.", ""]
    meta = [
        *((k, run.setting(k)) for k in ("policy", "split", "backend", "rules", "observation", "seed")),
        ("created", m.get("created_at")),
        ("git commit", m.get("git_commit")),
    ]
    lines += [" · ".join(f"**{k}** {v}" for k, v in meta if v not in (None, "")), ""]
    lines += [
        "## Results",
        "",
        metrics.markdown_table([(str(run.setting("policy", "run")), summary)]),
        wilson_markdown(summary),
        metrics.counts_line(summary) + ".",
        "",
    ]
    gc_note = (
        " GC: mean share of an episode's goal conditions met on its final state (ALFRED's goal-condition "
        "success; conditions that held from the start count too). PLW-GC: mean of GC·L*/max(L*, L)."
        if metrics.has_gc(summary)
        else ""
    )
    lines += [
        "SR: share of episodes whose final state meets the goal. PL: mean of success·L*/max(L*, L), "
        f"with L the executed non-`done` steps.{gc_note} The interval beside each SR is its 95% Wilson "
        "interval; compare two runs with `votabench compare` (docs/metrics.md).",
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
    ends = Counter(r.end_reason for r in run.records)
    if ends:
        lines += [
            "| end reason | episodes |",
            "|:---|---:|",
            *[f"| {k} | {v} |" for k, v in ends.most_common()],
            "",
        ]
    lines += usage_markdown(summary.get("usage"), summary.get("cache"))
    for p in plot_paths:
        if p.stem != "errors":
            lines += [f"![{p.stem}]({rel(p, out)})", ""]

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
    lines += [f"![errors]({rel(p, out)})\n" for p in plot_paths if p.stem == "errors"]
    if result["n_failed"]:
        lines += ["Most common reasons (object names replaced by X):", ""]
    for c in an.CATEGORIES:
        top = result["top_reasons"][c][:5]
        if top:
            lines.append(
                f"- **{an.CATEGORY_TITLES[c]}**: " + "; ".join(f"{md_escape(r)} ({n})" for r, n in top)
            )
    lines.append("")

    if chosen or traj:
        lines += ["## Trajectories", ""]
    shown_ids = [eid for _, eid in chosen] + [eid for eid in traj if eid not in {c[1] for c in chosen}]
    why = dict((eid, w) for w, eid in chosen)
    for eid in shown_ids:
        rec = by_id[eid]
        status = "success" if rec.success else "failure"
        lines += [
            f"### {why.get(eid, 'a typical success')}: `{eid}` ({rec.type_label}, {status})",
            "",
        ]
        if instr := instruction(rec):
            lines += [f"Goal: *{md_escape(instr)}*", ""]
        facts = [
            f"L={metrics.path_length(rec)}",
            f"L*={rec.expert_length}",
            f"end: {rec.end_reason}",
        ]
        if rec.goal_conditions_total is not None:
            facts.append(f"goal conditions met: {rec.goal_conditions_met}/{rec.goal_conditions_total}")
        if rec.goal_failures:
            facts.append("goal failures: " + md_escape("; ".join(map(str, rec.goal_failures))))
        if rec.error:
            facts.append("error: " + md_escape(rec.error.splitlines()[0][:200]))
        lines += [" · ".join(facts), "", _steps_table(rec, ea_by_id.get(eid)), ""]
        if eid in traj:
            lines += [f"![trajectory {eid}]({rel(traj[eid], out)})", ""]
    if warnings:
        lines += ["## Warnings", "", *[f"- {md_escape(w)}" for w in warnings], ""]
    median = statistics.median([metrics.path_length(r) for r in run.records]) if run.records else 0
    lines += [f"Median steps (L) per episode: {median}."]
    return "\n".join(lines) + "\n"
