"""``votabench eval``: run a policy over a split and print the paper's table."""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import typer

from votabench.cli.failures import is_user_os_error, os_message
from votabench.cli.selection import episode_ids, selected_types
from votabench.cli.spec import command
from votabench.runs.runspec import RunConfig
from votabench.spec import Cli, option, values_of


@dataclass
class PolicyOptions:
    """Policy options that ``eval`` forwards to the policy constructor, only when the user sets them."""

    model: str | None = option(None, "Policy option: model name or path.")
    base_url: str | None = option(None, "Policy option: server URL (OpenAI-compatible).")
    concurrency: int | None = option(None, "Policy option: requests in flight.")
    temperature: float | None = option(None, "Policy option: sampling temperature.")
    max_tokens: int | None = option(None, "Policy option: max new tokens.")
    prompt_mode: str | None = option(None, "Policy option: zero-shot | icl | sft.")
    # Forwarded (allow_download=True) only when given.
    allow_download: bool = option(
        False,
        "Policy option: download a --model that is not a local directory from the Hugging Face hub (hf).",
        cli=Cli(flags=("--allow-download",)),
    )


@dataclass
class EvalOptions:
    """The options of ``eval`` that are not the run's settings (:class:`RunConfig`)."""

    out: Path | None = option(None, "Run directory (default runs/<policy>-<split>-<time>).")
    resume: bool = option(False, "Continue the run in --out, skipping recorded episodes.")
    policy_arg: list[str] | None = option(None, "Other policy option key=value.")
    progress: bool = option(True, "Show a progress bar.")


FORWARDED = tuple(f.name for f in fields(PolicyOptions))


def register(app: typer.Typer) -> None:
    app.command("eval")(command(eval_cmd, RunConfig, PolicyOptions, EvalOptions))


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


def eval_cmd(**values: Any) -> None:
    """Evaluate a policy on VoTa-Bench and write a run directory (manifest, episodes.jsonl, summary)."""
    from rich.console import Console

    from votabench.cli import options as check
    from votabench.data import ensure_built
    from votabench.policies.recorded import apply_recorded_defaults
    from votabench.runner import RunError, Runner, default_out_dir, policy_accepts
    from votabench.scoring.metrics import counts_line, rich_table

    run = values_of(RunConfig, values)
    opts = EvalOptions(**values_of(EvalOptions, values))
    out, resume, policy = opts.out, opts.resume, run["policy"]
    # Bad values fail here, in one line, before the data is built or a run folder exists.
    run["split"], run["seed"] = check.split(run["split"]), check.seed(run["seed"])
    check.seconds(run["step_timeout"], "--step-timeout", zero_means="no limit")
    check.seconds(run["episode_timeout"], "--episode-timeout")
    check.out_dir(out)
    check.url(values["base_url"], "--base-url")
    cache = None if run["cache"] is None else Path(run["cache"]).expanduser()
    if cache is not None and cache.exists() and not cache.is_dir():
        raise typer.BadParameter(f"{run['cache']} is not a directory", param_hint="--cache")
    console = Console(stderr=True)
    ensure_built()  # fetches or builds the data, or raises with the commands to run

    given = values_of(PolicyOptions, values)
    policy_args = {k: v for k, v in given.items() if v is not None and v is not False}
    policy_args |= parse_policy_args(opts.policy_arg)
    # A trained checkpoint's prompt and observation modes, where the user set none (recorded in the manifest).
    policy_args, run["observation"], notes = apply_recorded_defaults(policy, policy_args, run["observation"])
    for note in notes:
        console.print(f"[yellow]note[/]: {note}", soft_wrap=True)
    if "seed" not in policy_args and policy_accepts(policy, "seed"):
        policy_args["seed"] = run["seed"]

    run |= {
        "policy_args": policy_args,
        "types": selected_types(run["types"]),
        "episodes": episode_ids(run["episodes"]),
        "step_timeout": run["step_timeout"] or None,  # 0: no limit
        "executor": check.executor(run["executor"]),
    }
    cfg = RunConfig(**run)
    split = cfg.split
    if resume and out is None:
        raise typer.BadParameter("--resume needs --out (the run directory to continue)")
    out_dir = out or default_out_dir(policy, split)
    try:
        res = Runner(cfg, out_dir, resume=resume, progress=opts.progress).run()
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
    _accounting_lines(console, res.summary)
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


def _accounting_lines(console: Any, summary: dict[str, Any]) -> None:
    """What the model calls cost, and what the cache of model calls answered."""
    from votabench.scoring.usage import usage_lines

    for line in usage_lines(summary.get("usage")):
        console.print(line, soft_wrap=True)
    cache = summary.get("cache")
    if cache:
        console.print(f"cache: {cache['hits']} hits, {cache['misses']} misses", soft_wrap=True)
