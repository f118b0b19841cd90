"""``votabench collect``: tree-search preference data, with a progress bar and a summary.

Imports nothing heavy at import time (``votabench --help`` loads this module); the work is imported
when the command runs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from votabench.cli.selection import episode_ids, selected_types
from votabench.cli.spec import command, parameters
from votabench.runs.runspec import ExecutorOptions, RunConfig
from votabench.spec import Cli, option, same_as, values_of
from votabench_treesearch.config import CollectConfig, SearchConfig


@dataclass
class CollectOptions:
    """The options of ``collect`` that are not the collection's settings (:class:`CollectConfig`)."""

    out: Path = option(Path("collect-out"), "Output directory (data files, images, collect/ log).")
    limit: int | None = same_as(RunConfig, "limit")
    types: list[str] | None = same_as(RunConfig, "types")
    episodes: list[str] | None = same_as(RunConfig, "episodes")
    episode_alias: list[str] | None = option(
        None, "Old spelling of --episodes.", cli=Cli(flags=("--episode",), hidden=True)
    )
    resume: bool = option(False, "Continue a collection in --out, skipping recorded episodes.")
    model: str | None = option(None, "Policy model (model policies).")
    base_url: str | None = option(None, "Policy server URL (openai policy).")
    judge_model: str | None = option(None, "Judge model (model judges).")
    judge_base_url: str | None = option(None, "Judge server URL (openai judge).")
    policy_arg: list[str] | None = option(None, "Extra policy option key=value; repeatable.")
    judge_arg: list[str] | None = option(None, "Extra judge option key=value; repeatable.")
    llamafactory: bool = option(True, "Also write LLaMA-Factory dataset files.")
    allow_download: bool = option(
        False,
        "Download a --model / --judge-model that is not a local directory from the Hugging Face hub (hf).",
        cli=Cli(flags=("--allow-download",)),
    )


_SEARCH = tuple(f.name for f in fields(SearchConfig))

if TYPE_CHECKING:
    from votabench.data.models import Episode
    from votabench_treesearch.search import TreeSearchCollector


def register(app: typer.Typer) -> None:
    options = [
        *parameters(CollectConfig, exclude=(*_SEARCH, "executor")),
        *parameters(CollectOptions),
        *parameters(SearchConfig),
        *parameters(ExecutorOptions),
    ]
    app.command(
        "collect", help="Collect SFT rows and action/state preference pairs by step-wise tree search."
    )(command(collect_cmd, options))
    app.command("collect-export", help="Convert a collection to LLaMA-Factory's dataset format.")(export_cmd)


def parse_kv(items: list[str] | None, what: str) -> dict[str, Any]:
    """``key=value`` options; values are read as JSON where they parse (numbers, true/false), else text."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise typer.BadParameter(f"{what} {item!r} is not of the form key=value")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def collect_cmd(**values: Any) -> None:
    """Search each episode, write its successful path's rows, and print a summary."""
    from rich.console import Console

    from votabench.cli import options as check

    o = CollectOptions(**values_of(CollectOptions, values))
    ray = ExecutorOptions(**values_of(ExecutorOptions, values))
    spec = values_of(CollectConfig, values)
    out, seed = o.out, values["seed"]
    split, seed = check.split(spec["split"]), check.seed(seed)  # bad values: one line, before any work
    check.out_dir(out)
    executor = check.executor(ray.executor)
    check.url(o.base_url, "--base-url")
    check.url(o.judge_base_url, "--judge-base-url")
    from votabench.data import load_episodes
    from votabench_treesearch.search import TreeSearchCollector

    console = Console(stderr=True)  # progress, hints and errors; stdout keeps only the summary table
    cfg = SearchConfig(**{**values_of(SearchConfig, spec), "seed": seed or 0})
    policy_args = parse_kv(o.policy_arg, "--policy-arg")
    if seed is not None:
        policy_args.setdefault("seed", seed)
    if o.model is not None:
        policy_args["model"] = o.model
    if o.base_url is not None:
        policy_args["base_url"] = o.base_url
    judge_args = parse_kv(o.judge_arg, "--judge-arg")
    if o.judge_model is not None:
        judge_args["model"] = o.judge_model
    if o.judge_base_url is not None:
        judge_args["base_url"] = o.judge_base_url
    if o.allow_download:  # to the policy and the judge that load models (eval's and train's spelling)
        from votabench import registry

        for reg, name, args in (
            (registry.policies, spec["policy"], policy_args),
            (registry.judges, spec["judge"], judge_args),
        ):
            if reg.accepts(name, "allow_download"):
                args["allow_download"] = True

    eps = load_episodes(
        split, types=selected_types(o.types), ids=episode_ids([*(o.episodes or []), *(o.episode_alias or [])])
    )
    if o.limit is not None:
        eps = eps[: o.limit]
    collector = TreeSearchCollector(
        spec["policy"],
        spec["judge"],
        backend=spec["backend"],
        policy_args=policy_args,
        judge_args=judge_args,
        config=cfg,
        workers=spec["workers"],
        episode_batch=spec["episode_batch"],
        executor=executor,
        ray={
            "address": ray.ray_address,
            "workers": ray.ray_workers,
            "cpus_per_worker": ray.ray_cpus_per_worker,
            "gpus_per_worker": ray.ray_gpus_per_worker,
        },
    )
    from votabench.loop.workers import sigterm_as_sigint

    try:
        with sigterm_as_sigint():  # a SIGTERM (a scheduler, `kill`) stops as Ctrl-C does: resumable
            summary = _run_with_progress(console, collector, eps, out, split, o.resume)
    except KeyboardInterrupt:
        # Finished episodes are already on disk (the log line is the commit point); nothing else to save.
        console.print(f"[yellow]interrupted[/]: rerun the same command with --resume to continue {out}")
        raise typer.Exit(130) from None
    print_summary(Console(), summary, out, log=console)
    if o.llamafactory:
        from votabench_treesearch.llamafactory import export

        counts = export(out)
        console.print(
            "LLaMA-Factory files: "
            + ", ".join(f"{n} ({c})" for n, c in counts.items())
            + f" in {out}/dataset_info.json"
        )


def _run_with_progress(
    console: Any, collector: TreeSearchCollector, eps: list[Episode], out: Path, split: str, resume: bool
) -> dict[str, Any]:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    progress = Progress(
        TextColumn("[bold]collect[/]"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[found]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
    )
    task = progress.add_task("collect", total=len(eps), found="")
    state = {"ok": 0, "n": 0, "pairs": 0}

    def on_start(todo: int, already: int) -> None:
        # Called once the output directory is open: a refused --out never shows an empty bar.
        if already:
            console.print(f"resuming: {already} episode(s) already recorded in {out}, {todo} to go")
        progress.update(task, total=len(eps), completed=already)
        progress.start()

    def on_episode(rec: dict[str, Any]) -> None:
        state["n"] += 1
        state["ok"] += rec["status"] == "success"
        state["pairs"] += rec["n_action"] + rec["n_state"]
        progress.update(task, advance=1, found=f"found {state['ok']}/{state['n']} · {state['pairs']} pairs")
        if rec["status"] == "error":
            progress.console.print(f"[red]error[/] {rec['episode_id']}: {rec['error']}")

    try:
        summary: dict[str, Any] = collector.collect(
            eps, out, split=split, resume=resume, on_episode=on_episode, on_start=on_start
        )
        return summary
    finally:
        progress.stop()


def print_summary(console: Any, s: dict[str, Any], out: Path, log: Any = None) -> None:
    """The summary table on ``console``; the error count on ``log`` (default: the same console)."""
    from rich.table import Table

    t = Table(title=f"tree-search collection: {out}", show_header=False)
    t.add_column(style="bold")
    t.add_column(justify="right")
    t.add_row("episodes", str(s["n_episodes"]))
    t.add_row("search success rate", f"{100 * s['success_rate']:.1f}% ({s['n_success']})")
    t.add_row("status", ", ".join(f"{k} {v}" for k, v in sorted(s["status"].items())))
    t.add_row("nodes expanded (per episode)", f"{s['nodes']} ({s['nodes_per_episode']:.1f})")
    t.add_row("judge calls", str(s["judge_calls"]))
    t.add_row("SFT rows", str(s["n_sft"]))
    t.add_row(
        "action pairs (per solved episode)", f"{s['n_action_pairs']} ({s['action_pairs_per_episode']:.2f})"
    )
    t.add_row(
        "state pairs (per solved episode)", f"{s['n_state_pairs']} ({s['state_pairs_per_episode']:.2f})"
    )
    ts = s["time_s"]
    total = ts["search"] or 1.0
    t.add_row(
        "time: env / policy / judge / other",
        " / ".join(f"{ts[k]:.2f}s ({100 * ts[k] / total:.0f}%)" for k in ("env", "policy", "judge", "other")),
    )
    rate = s["nodes_per_search_second"]
    t.add_row("nodes per search second", f"{rate:.0f}" if rate >= 100 else f"{rate:.3g}")
    console.print(t)
    if s["errors"]:
        (log or console).print(
            f"[red]{len(s['errors'])} episode(s) failed with an error[/]; see {out}/collect/episodes.jsonl"
        )


def export_cmd(
    data_dir: Annotated[Path, typer.Argument(help="A collection's output directory.")],
) -> None:
    """Write dataset_info.json and lf_*.json (sharegpt; ranking for DPO) next to the JSONL files."""
    from rich.console import Console

    from votabench_treesearch.llamafactory import export

    if not data_dir.is_dir():
        raise typer.BadParameter(f"{data_dir} is not a directory")
    counts = export(data_dir)
    Console().print(", ".join(f"{n}: {c}" for n, c in counts.items()) + f" -> {data_dir}/dataset_info.json")
