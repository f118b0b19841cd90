"""``votabench collect``: tree-search preference data, with a progress bar and a summary.

Imports nothing heavy at import time (``votabench --help`` loads this module); the work is imported
when the command runs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, cast

import typer

from votabench.cli.executor_options import Executor, RayAddress, RayCpus, RayGpus, RayWorkers
from votabench.cli.selection import EPISODES_HELP, TYPES_HELP, episode_ids, selected_types
from votabench.vocab import MAX_OUTPUTS

if TYPE_CHECKING:
    from votabench.data.models import Episode
    from votabench_treesearch.search import TreeSearchCollector


def register(app: typer.Typer) -> None:
    app.command(
        "collect", help="Collect SFT rows and action/state preference pairs by step-wise tree search."
    )(collect_cmd)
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


def collect_cmd(
    policy: Annotated[
        str, typer.Option(help="Sampling policy: a registered name or module:Class.")
    ] = "noisy-expert",
    judge: Annotated[
        str, typer.Option(help="Process-reward judge: a registered name or module:Class.")
    ] = "oracle",
    split: Annotated[
        str, typer.Option(help="Episodes to search: train (the paper's), seen or unseen.")
    ] = "train",
    out: Annotated[Path, typer.Option(help="Output directory (data files, images, collect/ log).")] = Path(
        "collect-out"
    ),
    limit: Annotated[int | None, typer.Option(min=1, help="Only the first N episodes of the split.")] = None,
    types: Annotated[list[str] | None, typer.Option("--types", help=TYPES_HELP)] = None,
    episodes: Annotated[list[str] | None, typer.Option("--episodes", help=EPISODES_HELP)] = None,
    episode_alias: Annotated[
        list[str] | None, typer.Option("--episode", hidden=True, help="Old spelling of --episodes.")
    ] = None,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes (episodes in parallel).")] = 1,
    episode_batch: Annotated[
        int,
        typer.Option(
            min=1, help="Episodes searched at once in one process, their sampling batched (local models)."
        ),
    ] = 1,
    resume: Annotated[
        bool, typer.Option(help="Continue a collection in --out, skipping recorded episodes.")
    ] = False,
    seed: Annotated[
        int | None, typer.Option(help="Layout seed (default 0); also passed to the policy.")
    ] = None,
    k: Annotated[int, typer.Option(help="Candidates sampled per node.")] = 5,
    temperature: Annotated[float, typer.Option(help="Sampling temperature.")] = 0.8,
    alpha: Annotated[float, typer.Option(help="Weight of the judge's score in r_total.")] = 0.5,
    tau: Annotated[float, typer.Option(help="Expand candidates with r_total >= tau.")] = 3.75,
    max_depth: Annotated[int, typer.Option(help="Planner outputs per path, done included.")] = MAX_OUTPUTS,
    max_nodes: Annotated[int, typer.Option(help="Nodes expanded per episode.")] = 200,
    max_judge_calls: Annotated[int, typer.Option(help="Candidates scored by the judge per episode.")] = 2000,
    max_seconds: Annotated[float, typer.Option(help="Wall time per episode.")] = 120.0,
    max_frontier: Annotated[int | None, typer.Option(help="Keep the best N children per level.")] = None,
    rejected_from: Annotated[str, typer.Option(help="Rejected siblings: below-tau or all.")] = "below-tau",
    observation: Annotated[str, typer.Option(help="Backend observation: text, image, both, none.")] = "text",
    render: Annotated[
        str, typer.Option(help="Images of: nodes (expanded states) or all (every candidate).")
    ] = "nodes",
    merge: Annotated[bool, typer.Option(help="Merge identical candidates at a node.")] = True,
    merge_states: Annotated[bool, typer.Option(help="Expand each world state once.")] = False,
    skip_solved_start: Annotated[
        bool, typer.Option(help="Skip episodes whose goal already holds at reset (no rows).")
    ] = True,
    model: Annotated[str | None, typer.Option(help="Policy model (model policies).")] = None,
    base_url: Annotated[str | None, typer.Option(help="Policy server URL (openai policy).")] = None,
    judge_model: Annotated[str | None, typer.Option(help="Judge model (model judges).")] = None,
    judge_base_url: Annotated[str | None, typer.Option(help="Judge server URL (openai judge).")] = None,
    policy_arg: Annotated[
        list[str] | None, typer.Option(help="Extra policy option key=value; repeatable.")
    ] = None,
    judge_arg: Annotated[
        list[str] | None, typer.Option(help="Extra judge option key=value; repeatable.")
    ] = None,
    backend: Annotated[str, typer.Option(help="Simulator backend (needs snapshot/restore).")] = "symbolic",
    llamafactory: Annotated[bool, typer.Option(help="Also write LLaMA-Factory dataset files.")] = True,
    executor: Executor = "local",
    ray_address: RayAddress = None,
    ray_workers: RayWorkers = 2,
    ray_cpus_per_worker: RayCpus = 1.0,
    ray_gpus_per_worker: RayGpus = 0.0,
) -> None:
    """Search each episode, write its successful path's rows, and print a summary."""
    from rich.console import Console

    from votabench.cli import options as check

    split, seed = check.split(split), check.seed(seed)  # bad values: one line, before any work
    check.out_dir(out)
    executor = check.executor(executor)
    check.url(base_url, "--base-url")
    check.url(judge_base_url, "--judge-base-url")
    from votabench.data import load_episodes
    from votabench_treesearch.config import Observation, RejectedFrom, Render, SearchConfig
    from votabench_treesearch.search import TreeSearchCollector

    console = Console(stderr=True)  # progress, hints and errors; stdout keeps only the summary table
    cfg = SearchConfig(
        k=k,
        temperature=temperature,
        alpha=alpha,
        tau=tau,
        max_depth=max_depth,
        max_nodes=max_nodes,
        max_judge_calls=max_judge_calls,
        max_seconds=max_seconds,
        max_frontier=max_frontier,
        merge_identical=merge,
        merge_states=merge_states,
        skip_solved_start=skip_solved_start,
        # SearchConfig checks these three (a one-line error), so the casts only name the type
        render=cast(Render, render),
        rejected_from=cast(RejectedFrom, rejected_from),
        seed=seed or 0,
        observation=cast(Observation, observation),
    )
    policy_args = parse_kv(policy_arg, "--policy-arg")
    if seed is not None:
        policy_args.setdefault("seed", seed)
    if model is not None:
        policy_args["model"] = model
    if base_url is not None:
        policy_args["base_url"] = base_url
    judge_args = parse_kv(judge_arg, "--judge-arg")
    if judge_model is not None:
        judge_args["model"] = judge_model
    if judge_base_url is not None:
        judge_args["base_url"] = judge_base_url

    eps = load_episodes(
        split, types=selected_types(types), ids=episode_ids([*(episodes or []), *(episode_alias or [])])
    )
    if limit is not None:
        eps = eps[:limit]
    collector = TreeSearchCollector(
        policy,
        judge,
        backend=backend,
        policy_args=policy_args,
        judge_args=judge_args,
        config=cfg,
        workers=workers,
        episode_batch=episode_batch,
        executor=executor,
        ray={
            "address": ray_address,
            "workers": ray_workers,
            "cpus_per_worker": ray_cpus_per_worker,
            "gpus_per_worker": ray_gpus_per_worker,
        },
    )
    from votabench.workers import sigterm_as_sigint

    try:
        with sigterm_as_sigint():  # a SIGTERM (a scheduler, `kill`) stops as Ctrl-C does: resumable
            summary = _run_with_progress(console, collector, eps, out, split, resume)
    except KeyboardInterrupt:
        # Finished episodes are already on disk (the log line is the commit point); nothing else to save.
        console.print(f"[yellow]interrupted[/]: rerun the same command with --resume to continue {out}")
        raise typer.Exit(130) from None
    print_summary(Console(), summary, out, log=console)
    if llamafactory:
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
        return collector.collect(
            eps, out, split=split, resume=resume, on_episode=on_episode, on_start=on_start
        )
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
