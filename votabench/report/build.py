"""``build_report`` (one run) and ``build_comparison`` (several runs side by side)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from votabench.errors import VotabenchError
from votabench.report.markdown import pick_failures, rel, render, safe_name
from votabench.report.plots import plot_errors, plot_sr_pl, plot_step_outcomes
from votabench.report.run import load_run, partial_note
from votabench.report.trajectories import trajectory_strip
from votabench.scoring import analysis as an
from votabench.scoring import metrics
from votabench.scoring.compare import name_runs
from votabench.scoring.usage import accounting


@dataclass
class ReportResult:
    name: str  # the run's policy; in a comparison its run name (as `compare` names it)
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
    summary |= accounting(run.records)  # tokens, latency and the cache's counts, where there are any
    if run.n_selected is not None:
        summary |= {"n_selected": run.n_selected, "n_recorded": len(run.records), "complete": not run.partial}
    result = an.analyze(run.records)
    by_id = {r.episode_id: r for r in run.records}
    ea_by_id = {a["episode_id"]: a for a in result["episodes"]}

    plot_paths: list[Path] = []
    if plots and run.records:
        name = run.setting("policy", run.path.name)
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
            (r for r in run.records if r.success),
            key=lambda r: (metrics.path_length(r), r.episode_id),
        )
        typical_success = [successes[len(successes) // 2].episode_id] if successes else []
        shown = [eid for _, eid in chosen] + (typical_success if len(chosen) < n_trajectories else [])
        for eid in shown:
            try:
                p, differs = trajectory_strip(
                    by_id[eid], run.manifest, out / "trajectories" / f"{safe_name(eid)}.png"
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

    md = render(run, summary, result, chosen, by_id, ea_by_id, plot_paths, traj, out, warnings)
    md_path = out / "report.md"
    md_path.write_text(md)
    (out / "analysis.json").write_text(json.dumps({"summary": summary, "analysis": result}, indent=1) + "\n")
    return ReportResult(
        str(run.setting("policy", run.path.name)),
        out,
        md_path,
        plot_paths,
        list(traj.values()),
        summary,
        result,
        warnings,
    )


# -------------------------------------------------------------------------------------- comparison
def build_comparison(
    run_dirs: Sequence[Path], out_dir: Path, *, n_trajectories: int = 4, plots: bool = True
) -> tuple[Path, list[ReportResult]]:
    """One report per run (``out_dir/<run name>/``) and ``out_dir/comparison.md``: the SR/PL table with
    one row per run and the error table with one column per run, as the paper compares methods. Each run
    is named as ``compare`` names it (:func:`votabench.scoring.compare.name_runs`: its policy, else its
    directory's name where two runs share a policy), in the tables and in the results returned."""
    out_dir = Path(out_dir)
    results = [
        build_report(d, out_dir / safe_name(Path(d).name), n_trajectories=n_trajectories, plots=plots)
        for d in run_dirs
    ]
    names = name_runs(run_dirs)
    results = [replace(r, name=n) for r, n in zip(results, names, strict=True)]
    splits = sorted({str(load_run(d).setting("split", "?")) for d in run_dirs})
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
        link = rel(r.markdown, out_dir)
        counts = [s["n_episodes"], s["n_success"], s["n_invalid_outputs"], s["n_crashed"]]
        lines.append(f"| {name} | " + " | ".join(map(str, counts)) + f" | [{link}]({link}) |")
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
