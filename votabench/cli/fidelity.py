"""``votabench fidelity``: the fidelity report of :mod:`votabench.loop.fidelity` as a table (and JSON)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from votabench.vocab import MAX_OUTPUTS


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
        limit: int | None = typer.Option(
            None,
            "--limit",
            min=1,
            help="only the first N episodes of each split (N >= 1; leave it out for all)",
        ),
    ) -> None:
        """Replay the upstream expert plans and run the project's expert; print rates and every failure."""
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
        from rich.table import Table

        from votabench.loop.fidelity import SPLITS, run_fidelity, sample_train, select_episodes
        from votabench.world.rules import Rules

        try:
            seed_list = [int(s) for s in seeds.split(",") if s.strip()]
        except ValueError:
            raise typer.BadParameter(f"--seeds {seeds!r}: expected integers like 0,1,2") from None
        if split not in SPLITS:
            raise typer.BadParameter(f"--split {split!r}: choose seen, unseen or valid")
        try:
            Rules.resolve(rules)
        except ValueError as e:
            raise typer.BadParameter(str(e)) from None
        episodes = select_episodes(split, limit)
        train_eps = sample_train(train) or None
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
            f"replay, {MAX_OUTPUTS}-output limit",
            *["" for _ in seed_list],
            _rate(rep["within_limit"]["success"], rep["within_limit"]["n"]),
        )
        table.add_row(
            "expert",
            *[_rate(exp["per_seed"][str(s)]["success"], len(episodes)) for s in seed_list],
            _rate(exp["success"], exp["n"]),
        )
        table.add_row(
            f"expert, L* <= {MAX_OUTPUTS}",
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
