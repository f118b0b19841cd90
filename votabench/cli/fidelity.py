"""``votabench fidelity``: replay the upstream expert plans and run the project's expert on the symbolic
world.

The upstream plans were validated in AI2-THOR by their authors, so every replay failure points at a
difference between our semantics and THOR's. Each plan is executed in full (then ``done``); a second
column counts success under the evaluator's 25-output limit, which 12 upstream plans exceed.

Two invariants are counted as well, so that a layout bug cannot hide behind a reached goal: episode-seeds
whose goal already holds at reset (ALFRED never starts an episode so; a policy saying ``done`` at once
would succeed), and upstream-plan steps that fail during replay (each step succeeded in THOR).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

if TYPE_CHECKING:
    from votabench.data.models import Episode

MAX_OUTPUTS = 25


def _first_failed_step(results: list[tuple[str, Any]]) -> str:
    for k, (step, r) in enumerate(results, 1):
        if not r.success:
            return f"step {k} {step!r} failed: {r.message or r.reason}"
    return "every step succeeded"


def replay_episode(backend: Any, episode: Episode, seed: int) -> dict[str, Any]:
    """Run the upstream plan; goal after the whole plan and after the first 25 outputs, whether the goal
    held at reset, and every plan step that failed."""
    backend.reset(episode, seed)
    at_reset = backend.goal_satisfied()
    results = []
    ok_25: bool | None = None
    for k, step in enumerate(episode.expert_plan, 1):
        results.append((step, backend.step(step)))
        if k == MAX_OUTPUTS:
            ok_25 = backend.goal_satisfied()
    ok = backend.goal_satisfied()
    if ok_25 is None:  # the plan and its `done` fit in the budget
        ok_25 = ok
    failed_steps = [
        {"index": k, "step": step, "message": r.message or r.reason}
        for k, (step, r) in enumerate(results, 1)
        if not r.success
    ]
    out: dict[str, Any] = {
        "success": ok,
        "success_within_limit": ok_25,
        "length": len(episode.expert_plan),
        "goal_at_reset": at_reset,
        "failed_steps": failed_steps,
    }
    if not ok:
        report = backend.goal_report()
        out["reason"] = f"goal not met ({'; '.join(report.failures)}); {_first_failed_step(results)}"
    return out


def expert_episode(backend: Any, episode: Episode, seed: int) -> dict[str, Any]:
    """Plan with the project's expert from the initial state and execute the plan."""
    from votabench.expert import ExpertError, solve

    backend.reset(episode, seed)
    at_reset = backend.goal_satisfied()
    try:
        plan = solve(backend.state, episode)
    except ExpertError as e:
        return {"success": False, "length": None, "reason": str(e), "goal_at_reset": at_reset}
    results = [(s, backend.step(s)) for s in plan]
    ok = backend.goal_satisfied()
    out: dict[str, Any] = {"success": ok, "length": len(plan), "goal_at_reset": at_reset}
    if not ok:
        out["reason"] = (
            f"goal not met ({'; '.join(backend.goal_report().failures)}); {_first_failed_step(results)}"
        )
    return out


def run_fidelity(
    episodes: list[Episode],
    seeds: Iterable[int],
    rules: str = "reference",
    train: list[Episode] | None = None,
    advance: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """The fidelity report as a dict (the ``--json`` shape)."""
    from votabench.backends.symbolic import SymbolicBackend

    seeds = list(seeds)
    be = SymbolicBackend(rules=rules, observation="none")
    failures: list[dict[str, Any]] = []
    rep: dict[str, Any] = {
        "n": 0,
        "success": 0,
        "within_limit": {"n": 0, "success": 0},
        "failed_steps": {"n": 0, "episodes": 0},
        "per_seed": {},
    }
    at_reset: dict[str, Any] = {"checked": 0, "n": 0, "cases": []}

    def check_reset(ep: Episode, seed: int, held: bool, split: str) -> int:
        at_reset["checked"] += 1
        if not held:
            return 0
        at_reset["n"] += 1
        at_reset["cases"].append({"episode": ep.id, "seed": seed, "split": split})
        failures.append(
            {
                "episode": ep.id,
                "seed": seed,
                "policy": "goal at reset",
                "reason": "the goal already holds before any step (saying `done` at once would succeed)",
            }
        )
        return 1

    exp = {
        "n": 0,
        "success": 0,
        "n_lstar_le_25": 0,
        "success_lstar_le_25": 0,
        "n_compared": 0,
        "not_longer_than_lstar": 0,
        "per_seed": {},
    }
    for seed in seeds:
        r_ok = e_ok = n_reset = n_steps = 0
        for ep in episodes:
            r = replay_episode(be, ep, seed)
            n_reset += check_reset(ep, seed, r["goal_at_reset"], ep.split)
            if r["failed_steps"]:
                n_steps += len(r["failed_steps"])
                rep["failed_steps"]["n"] += len(r["failed_steps"])
                rep["failed_steps"]["episodes"] += 1
                steps = "; ".join(
                    f"step {f['index']} {f['step']!r}: {f['message']}" for f in r["failed_steps"]
                )
                failures.append(
                    {
                        "episode": ep.id,
                        "seed": seed,
                        "policy": "replay (step failed)",
                        "reason": f"{steps} (goal {'reached' if r['success'] else 'not reached'})",
                        "steps": r["failed_steps"],
                    }
                )
            rep["n"] += 1
            rep["success"] += r["success"]
            rep["within_limit"]["n"] += 1
            rep["within_limit"]["success"] += r["success_within_limit"]
            r_ok += r["success"]
            if not r["success"]:
                failures.append({"episode": ep.id, "seed": seed, "policy": "replay", "reason": r["reason"]})
            elif not r["success_within_limit"]:
                failures.append(
                    {
                        "episode": ep.id,
                        "seed": seed,
                        "policy": "replay (25-output limit)",
                        "reason": f"the plan has {r['length']} steps, more than the 25-output budget",
                    }
                )
            x = expert_episode(be, ep, seed)
            exp["n"] += 1
            exp["success"] += x["success"]
            e_ok += x["success"]
            lstar = ep.expert_length or 0
            if lstar <= MAX_OUTPUTS:
                exp["n_lstar_le_25"] += 1
                exp["success_lstar_le_25"] += x["success"]
            if x["success"] and lstar:
                exp["n_compared"] += 1
                exp["not_longer_than_lstar"] += x["length"] <= lstar
            if not x["success"]:
                failures.append({"episode": ep.id, "seed": seed, "policy": "expert", "reason": x["reason"]})
            if advance:
                advance(1)
        rep["per_seed"][str(seed)] = {
            "n": len(episodes),
            "success": r_ok,
            "goal_at_reset": n_reset,
            "failed_steps": n_steps,
        }
        exp["per_seed"][str(seed)] = {"n": len(episodes), "success": e_ok}
    out: dict[str, Any] = {
        "rules": be.rules.name(),
        "seeds": seeds,
        "n_episodes": len(episodes),
        "replay": rep,
        "expert": exp,
        "goal_at_reset": at_reset,
        "failures": failures,
    }
    if train:
        t_ok = t_reset = 0
        for ep in train:
            x = expert_episode(be, ep, seeds[0] if seeds else 0)
            t_reset += check_reset(ep, seeds[0] if seeds else 0, x["goal_at_reset"], "train")
            t_ok += x["success"]
            if not x["success"]:
                failures.append(
                    {
                        "episode": ep.id,
                        "seed": seeds[0] if seeds else 0,
                        "policy": "expert (train)",
                        "reason": x["reason"],
                    }
                )
            if advance:
                advance(1)
        out["expert_train"] = {"n": len(train), "success": t_ok, "goal_at_reset": t_reset}
    return out


def _rate(ok: int, n: int) -> str:
    return f"{100.0 * ok / n:.2f}% ({ok}/{n})" if n else "-"


def register(app: typer.Typer) -> None:
    @app.command("fidelity")
    def fidelity(
        split: str = typer.Option("seen", "--split", help="seen, unseen, or valid (both)"),
        seeds: str = typer.Option("0,1,2", "--seeds", help="comma-separated layout seeds"),
        rules: str = typer.Option("reference", "--rules", help="rules preset or preset:key=value,..."),
        train: int = typer.Option(
            0, "--train", help="also run the expert on this many train episodes (-1: all)"
        ),
        json_out: Path | None = typer.Option(None, "--json", help="write the full report to this JSON file"),
        limit: int = typer.Option(0, "--limit", help="only the first N episodes of each split (0: all)"),
    ) -> None:
        """Replay the upstream expert plans and run the project's expert; print rates and every failure."""
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
        from rich.table import Table

        from votabench.data import load_episodes
        from votabench.world.rules import Rules

        try:
            seed_list = [int(s) for s in seeds.split(",") if s.strip()]
        except ValueError:
            raise typer.BadParameter(f"--seeds {seeds!r}: expected integers like 0,1,2") from None
        splits = {"seen": ["seen"], "unseen": ["unseen"], "valid": ["seen", "unseen"]}.get(split)
        if splits is None:
            raise typer.BadParameter(f"--split {split!r}: choose seen, unseen or valid")
        try:
            Rules.resolve(rules)
        except ValueError as e:
            raise typer.BadParameter(str(e)) from None
        episodes = [e for s in splits for e in (load_episodes(s)[:limit] if limit > 0 else load_episodes(s))]
        train_eps = None
        if train:
            all_train = load_episodes("train")
            train_eps = all_train if train < 0 else all_train[:: max(1, len(all_train) // train)][:train]
        total = len(episodes) * len(seed_list) + len(train_eps or [])
        console, log = Console(), Console(stderr=True)  # results on stdout; progress and hints on stderr
        with Progress(
            TextColumn("[bold]fidelity"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            console=log,
            transient=True,
        ) as progress:
            task = progress.add_task("episodes", total=total)
            report = run_fidelity(
                episodes, seed_list, rules, train_eps, advance=lambda k: progress.advance(task, k)
            )
        report["split"] = split
        rep, exp = report["replay"], report["expert"]
        table = Table(
            title=f"Fidelity on {split} ({len(episodes)} episodes, seeds {seeds}, rules {report['rules']})"
        )
        table.add_column("check")
        for s in seed_list:
            table.add_column(f"seed {s}", justify="right")
        table.add_column("all", justify="right")
        table.add_row(
            "replay, whole plan",
            *[_rate(rep["per_seed"][str(s)]["success"], len(episodes)) for s in seed_list],
            _rate(rep["success"], rep["n"]),
        )
        table.add_row(
            "replay, plan steps failed",
            *[str(rep["per_seed"][str(s)]["failed_steps"]) for s in seed_list],
            f"{rep['failed_steps']['n']} in {rep['failed_steps']['episodes']} episode-seeds",
        )
        table.add_row(
            "goal held at reset",
            *[str(rep["per_seed"][str(s)]["goal_at_reset"]) for s in seed_list],
            f"{report['goal_at_reset']['n']} of {report['goal_at_reset']['checked']}",
        )
        table.add_row(
            "replay, 25-output limit",
            *["" for _ in seed_list],
            _rate(rep["within_limit"]["success"], rep["within_limit"]["n"]),
        )
        table.add_row(
            "expert",
            *[_rate(exp["per_seed"][str(s)]["success"], len(episodes)) for s in seed_list],
            _rate(exp["success"], exp["n"]),
        )
        table.add_row(
            "expert, L* <= 25",
            *["" for _ in seed_list],
            _rate(exp["success_lstar_le_25"], exp["n_lstar_le_25"]),
        )
        table.add_row(
            "expert plan <= L*",
            *["" for _ in seed_list],
            _rate(exp["not_longer_than_lstar"], exp["n_compared"]),
        )
        if "expert_train" in report:
            t = report["expert_train"]
            table.add_row("expert, train", *["" for _ in seed_list], _rate(t["success"], t["n"]))
        console.print(table)
        fails = report["failures"]
        if fails:
            console.print(f"[bold]{len(fails)} failure(s):[/bold]")
            for f in fails:
                console.print(
                    f"  [red]{f['policy']}[/red] {f['episode']} seed {f['seed']}: {f['reason']}",
                    highlight=False,
                    soft_wrap=True,
                )
        else:
            console.print("[green]no failures[/green]")
        if json_out is not None:
            json_out.parent.mkdir(parents=True, exist_ok=True)
            json_out.write_text(json.dumps(report, indent=1))
            log.print(f"report written to {json_out}")
