"""``votabench eval``: run a policy over a split and print the paper's table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

# Policy options that ``eval`` forwards to the policy constructor, only when the user sets them.
FORWARDED = ("model", "base_url", "concurrency", "temperature", "max_tokens", "prompt_mode")


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_cmd)


def _split_list(values: list[str] | None) -> list[str] | None:
    """Repeated and comma-separated values as one list (``--types heat,cool --types clean``)."""
    if not values:
        return None
    out = [v.strip() for item in values for v in item.split(",") if v.strip()]
    return out or None


def resolve_types(values: list[str] | None) -> list[str] | None:
    """Type labels from what users type: ``"Heat & Place"``, ``Heat&Place``, ``heat`` or a task type."""
    from votabench.data import LABEL_ORDER, TYPE_LABELS

    if not values:
        return None
    out = []
    for v in values:
        key = v.lower().replace(" ", "").replace("_", "")
        match = [
            label
            for task, label in TYPE_LABELS.items()
            if key in (label.lower().replace(" ", ""), task.replace("_", ""), label.split()[0].lower())
        ]
        if not match:
            short = ", ".join(lab.split()[0].lower() for lab in LABEL_ORDER)
            raise typer.BadParameter(f"unknown task type {v!r}; use one of: {short} (or the full labels)")
        out.append(match[0])
    return out


def _episode_ids(values: list[str] | None) -> list[str] | None:
    """Episode ids, comma-separated or repeated; ``@FILE`` reads one id per line."""
    ids = []
    for v in _split_list(values) or []:
        if v.startswith("@"):
            ids += [ln.strip() for ln in Path(v[1:]).read_text().splitlines() if ln.strip()]
        else:
            ids.append(v)
    return ids or None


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
    types: Annotated[
        list[str] | None, typer.Option("--types", help="Task types to keep, e.g. heat,cool.")
    ] = None,
    limit: Annotated[int | None, typer.Option(min=0, help="Run only the first N selected episodes.")] = None,
    episodes: Annotated[
        list[str] | None, typer.Option("--episodes", help="Episode ids (comma-separated, or @FILE).")
    ] = None,
    lanes: Annotated[
        int, typer.Option(min=1, help="Episodes in flight (one batched policy call per step).")
    ] = 16,
    workers: Annotated[
        int, typer.Option(min=0, help="Worker processes (for heavy backends); 0 = this process.")
    ] = 0,
    seed: Annotated[
        int | None, typer.Option(help="Layout seed (also given to policies that take one).")
    ] = None,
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
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Evaluate a policy on VoTa-Bench and write a run directory (manifest, episodes.jsonl, summary)."""
    from rich.console import Console

    from votabench.data import ensure_built
    from votabench.metrics import counts_line, rich_table
    from votabench.policies.recorded import apply_recorded_defaults
    from votabench.runner import RunConfig, Runner, default_out_dir, policy_accepts

    console = Console(stderr=True)
    ensure_built()  # fetches or builds the data, or raises with the commands to run

    given = {"model": model, "base_url": base_url, "concurrency": concurrency, "temperature": temperature}
    given |= {"max_tokens": max_tokens, "prompt_mode": prompt_mode}
    policy_args = {k: v for k, v in given.items() if v is not None}
    policy_args |= parse_policy_args(policy_arg)
    # A trained checkpoint's prompt and observation modes, where the user set none (recorded in the manifest).
    policy_args, observation = apply_recorded_defaults(policy, policy_args, observation)
    seed = 0 if seed is None else seed  # an omitted --seed is seed 0, recorded the same way
    if "seed" not in policy_args and policy_accepts(policy, "seed"):
        policy_args["seed"] = seed

    cfg = RunConfig(
        policy=policy,
        policy_args=policy_args,
        split=split,
        types=resolve_types(_split_list(types)),
        limit=limit,
        episodes=_episode_ids(episodes),
        lanes=lanes,
        workers=workers,
        seed=seed,
        backend=backend,
        rules=rules,
        observation=observation,
        step_timeout=step_timeout or None,
        episode_timeout=episode_timeout,
    )
    if resume and out is None:
        raise typer.BadParameter("--resume needs --out (the run directory to continue)")
    out_dir = out or default_out_dir(policy, split)
    res = Runner(cfg, out_dir, resume=resume, progress=progress).run()

    title = (
        f"{policy} on {split} ({res.summary['n_episodes']}/{res.n_selected} episodes, {res.elapsed_s:.1f} s)"
    )
    Console().print(rich_table(res.summary, name=policy, title=title))
    console.print(counts_line(res.summary))
    if res.n_skipped:
        console.print(f"resumed: {res.n_skipped} episodes were already recorded, {res.n_new} run now")
    console.print(f"run written to [bold]{res.out_dir}[/]")
    if res.interrupted:
        console.print(f"[yellow]interrupted[/]: rerun with --resume --out {res.out_dir} to finish")
        raise typer.Exit(130)
