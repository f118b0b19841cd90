"""``votabench eval``: run a policy over a split and print the paper's table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from votabench.cli.executor_options import Executor, RayAddress, RayCpus, RayGpus, RayWorkers
from votabench.cli.failures import is_user_os_error, os_message
from votabench.cli.selection import EPISODES_HELP, TYPES_HELP, episode_ids, selected_types

# Policy options that ``eval`` forwards to the policy constructor, only when the user sets them.
FORWARDED = ("model", "base_url", "concurrency", "temperature", "max_tokens", "prompt_mode")


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_cmd)


def parse_policy_args(pairs: list[str] | None) -> dict[str, Any]:
    """``key=value`` pairs; a value that is valid JSON (numbers, true, lists) is decoded, else kept."""
    out: dict[str, Any] = {}
    for p in pairs or []:
        key, sep, value = p.partition("=")
        if not sep or not key.strip():
            raise typer.BadParameter(f"--policy-arg {p!r} is not of the form key=value")
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            out[key.strip()] = value
    return out


def eval_cmd(
    policy: Annotated[
        str,
        typer.Option("--policy", "-p", help="A registered policy (see `votabench list`) or module:Class."),
    ],
    split: Annotated[str, typer.Option(help="seen | unseen | train")] = "seen",
    types: Annotated[list[str] | None, typer.Option("--types", help=TYPES_HELP)] = None,
    limit: Annotated[int | None, typer.Option(min=0, help="Run only the first N selected episodes.")] = None,
    episodes: Annotated[list[str] | None, typer.Option("--episodes", help=EPISODES_HELP)] = None,
    lanes: Annotated[
        int, typer.Option(min=1, help="Episodes in flight (one batched policy call per step).")
    ] = 16,
    workers: Annotated[
        int, typer.Option(min=0, help="Worker processes (for heavy backends); 0 = this process.")
    ] = 0,
    seed: Annotated[
        int, typer.Option(help="Layout seed (also given to policies that take one).", show_default=True)
    ] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Run directory (default runs/<policy>-<split>-<time>).")
    ] = None,
    resume: Annotated[
        bool, typer.Option(help="Continue the run in --out, skipping recorded episodes.")
    ] = False,
    backend: Annotated[str, typer.Option(help="symbolic | ai2thor")] = "symbolic",
    rules: Annotated[
        str,
        typer.Option(
            help="Rule flags: reference | strict | free, or e.g. reference:slice_requires_knife=true."
        ),
    ] = "reference",
    observation: Annotated[
        str | None,
        typer.Option(help="text | image | both | none (default: what an hf checkpoint records, else text)"),
    ] = None,
    model: Annotated[str | None, typer.Option(help="Policy option: model name or path.")] = None,
    base_url: Annotated[
        str | None, typer.Option(help="Policy option: server URL (OpenAI-compatible).")
    ] = None,
    concurrency: Annotated[int | None, typer.Option(help="Policy option: requests in flight.")] = None,
    temperature: Annotated[float | None, typer.Option(help="Policy option: sampling temperature.")] = None,
    max_tokens: Annotated[int | None, typer.Option(help="Policy option: max new tokens.")] = None,
    prompt_mode: Annotated[str | None, typer.Option(help="Policy option: zero-shot | icl | sft.")] = None,
    policy_arg: Annotated[
        list[str] | None, typer.Option("--policy-arg", help="Other policy option key=value.")
    ] = None,
    step_timeout: Annotated[
        float,
        typer.Option(min=0, help="Seconds a policy call may take; 0 = no limit (the call runs inline)."),
    ] = 300.0,
    episode_timeout: Annotated[float | None, typer.Option(help="Seconds an episode may take.")] = None,
    max_infra_errors: Annotated[
        int,
        typer.Option(
            min=0, help="Stop after this many consecutive episodes fail on infrastructure errors; 0 = never."
        ),
    ] = 20,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    executor: Executor = "local",
    ray_address: RayAddress = None,
    ray_workers: RayWorkers = 2,
    ray_cpus_per_worker: RayCpus = 1.0,
    ray_gpus_per_worker: RayGpus = 0.0,
) -> None:
    """Evaluate a policy on VoTa-Bench and write a run directory (manifest, episodes.jsonl, summary)."""
    from rich.console import Console

    from votabench.cli import options as check
    from votabench.data import ensure_built
    from votabench.metrics import counts_line, rich_table
    from votabench.policies.recorded import apply_recorded_defaults
    from votabench.runner import RunConfig, RunError, Runner, default_out_dir, policy_accepts

    # Bad values fail here, in one line, before the data is built or a run folder exists.
    split, seed = check.split(split), check.seed(seed)
    check.seconds(step_timeout, "--step-timeout", zero_means="no limit")
    check.seconds(episode_timeout, "--episode-timeout")
    check.out_dir(out)
    check.url(base_url, "--base-url")
    console = Console(stderr=True)
    ensure_built()  # fetches or builds the data, or raises with the commands to run

    given = {"model": model, "base_url": base_url, "concurrency": concurrency, "temperature": temperature}
    given |= {"max_tokens": max_tokens, "prompt_mode": prompt_mode}
    policy_args = {k: v for k, v in given.items() if v is not None}
    policy_args |= parse_policy_args(policy_arg)
    # A trained checkpoint's prompt and observation modes, where the user set none (recorded in the manifest).
    policy_args, observation, notes = apply_recorded_defaults(policy, policy_args, observation)
    for note in notes:
        console.print(f"[yellow]note[/]: {note}", soft_wrap=True)
    seed = 0 if seed is None else seed  # an omitted --seed is seed 0, recorded the same way
    if "seed" not in policy_args and policy_accepts(policy, "seed"):
        policy_args["seed"] = seed

    cfg = RunConfig(
        policy=policy,
        policy_args=policy_args,
        split=split,
        types=selected_types(types),
        limit=limit,
        episodes=episode_ids(episodes),
        lanes=lanes,
        workers=workers,
        seed=seed,
        backend=backend,
        rules=rules,
        observation=observation,
        step_timeout=step_timeout or None,
        episode_timeout=episode_timeout,
        max_infra_errors=max_infra_errors,
        executor=check.executor(executor),
        ray_address=ray_address,
        ray_workers=ray_workers,
        ray_cpus_per_worker=ray_cpus_per_worker,
        ray_gpus_per_worker=ray_gpus_per_worker,
    )
    if resume and out is None:
        raise typer.BadParameter("--resume needs --out (the run directory to continue)")
    out_dir = out or default_out_dir(policy, split)
    try:
        res = Runner(cfg, out_dir, resume=resume, progress=progress).run()
    except OSError as e:
        if not (is_user_os_error(e) and (out_dir / "episodes.jsonl").is_file()):
            raise
        raise RunError(  # a full disk mid-run: the finished episodes are on disk
            f"{os_message(e)}; the finished episodes are kept: rerun with --resume --out {out_dir}"
        ) from e

    title = (
        f"{policy} on {split} ({res.summary['n_episodes']}/{res.n_selected} episodes, {res.elapsed_s:.1f} s)"
    )
    Console().print(rich_table(res.summary, name=policy, title=title))
    console.print(counts_line(res.summary))
    if res.n_skipped:
        console.print(f"resumed: {res.n_skipped} episodes were already recorded, {res.n_new} run now")
    console.print(f"run written to [bold]{res.out_dir}[/]")
    _infra_lines(console, res)
    if res.interrupted:
        console.print(f"[yellow]interrupted[/]: rerun with --resume --out {res.out_dir} to finish")
        raise typer.Exit(130)


def _infra_lines(console: Any, res: Any) -> None:
    """What to do about infrastructure errors (not the model's results: a resume redoes them). A run that
    ends with some exits 3, as one that stopped early on them."""
    if res.n_retried:
        console.print(f"retried: {res.n_retried} episodes that had failed on infrastructure errors")
    if res.stop_reason:
        console.print(
            f"[red]stopped early[/]: {res.stop_reason}. Finished episodes are saved; fix the cause, "
            f"then rerun with --resume --out {res.out_dir}"
        )
        raise typer.Exit(3)
    n = res.summary.get("n_infra_errors", 0)
    if n and not res.interrupted:
        console.print(
            f"[yellow]incomplete[/]: {n} episodes failed on infrastructure errors (network, server, "
            f"worker), not the model; rerun with --resume --out {res.out_dir} to run them again"
        )
        raise typer.Exit(3)
