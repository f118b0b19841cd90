"""``votabench compare RUN_A RUN_B ...``: paired differences with intervals, per type and overall."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("compare")(compare_cmd)


def compare_cmd(
    runs: Annotated[
        list[Path] | None,
        typer.Argument(help="Run directories; the first is the reference the others are compared to."),
    ] = None,
    group: Annotated[
        list[str] | None,
        typer.Option(
            "--group",
            help="NAME=DIR,DIR,...: several seeds of one method, compared as one (repeatable): trials "
            "resampled, seeds paired across groups (by layout seed, else by order) and a t-interval over "
            "seeds. Groups come after the positional runs.",
        ),
    ] = None,
    resamples: Annotated[int, typer.Option(min=1, help="Bootstrap resamples.")] = 10_000,
    seed: Annotated[
        int, typer.Option(help="Seed of the bootstrap (same inputs and seed, same intervals).")
    ] = 0,
    force: Annotated[
        bool, typer.Option(help="Compare runs whose split, layout seed, rules or backend differ.")
    ] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the result as JSON instead of markdown.")
    ] = False,
    plot: Annotated[
        Path | None,
        typer.Option(
            help="Also draw the differences with their intervals per type to this PNG (plots extra)."
        ),
    ] = None,
) -> None:
    """Compare runs on the episodes they share: SR and PL of each, the paired difference to the first run
    with a seeded bootstrap 95% interval, and McNemar's exact test for SR; groups of seeds with the
    trial-clustered, seed-paired bootstrap and a t-interval over seeds (docs/metrics.md)."""
    from votabench.scoring import compare as cmp

    groups = [
        cmp.load_group(name, [d]) for name, d in zip(cmp.name_runs(runs or []), runs or [], strict=True)
    ]
    for spec in group or []:
        name, dirs = cmp.parse_group(spec)
        groups.append(cmp.load_group(name, dirs))
    names = [g.name for g in groups]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise cmp.CompareError(f"two runs or groups are both named {dup[0]!r}; give each group its own NAME")
    if len(groups) < 2:
        raise cmp.CompareError("give at least two run directories (or two --group NAME=DIR,...)")
    warnings = cmp.check_comparable(groups, force=force)
    result = cmp.compare(groups, resamples=resamples, seed=seed)
    result["warnings"] = warnings + result["warnings"]
    if plot is not None:
        cmp.plot(result, plot)
    if as_json:
        typer.echo(json.dumps(result, indent=2))
    else:
        typer.echo(cmp.markdown(result), nl=False)
    if plot is not None:
        typer.echo(f"wrote {plot}", err=True)
