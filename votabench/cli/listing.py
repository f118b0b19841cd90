"""``votabench list``: splits, task types, policies, judges and backends."""

from __future__ import annotations

import importlib.util
from typing import Annotated, Any

import typer

SECTIONS = ("splits", "types", "policies", "judges", "backends")


def register(app: typer.Typer) -> None:
    app.command("list")(list_cmd)


def _importable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _plugin_requires(spec: str) -> tuple[tuple[str, ...], str | None]:
    """A plugin package's declared ``REQUIRES`` and ``EXTRA`` (its light ``__init__`` only is imported)."""
    package = spec.partition(":")[0].partition(".")[0]
    if package == "votabench" or not _importable(package):
        return (), None
    try:
        mod = importlib.import_module(package)
    except Exception:  # a broken plugin is reported by its own module check
        return (), None
    return tuple(getattr(mod, "REQUIRES", ())), getattr(mod, "EXTRA", None)


def _registry_rows(reg: Any) -> list[tuple[str, str, str]]:
    """(name, target, status) without importing the targets: heavy plugins stay unloaded."""
    rows = []
    for name in reg.names():
        spec = reg.spec(name)
        if spec is None:
            obj = reg.get(name)
            spec = f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', '?')}"
        requires, extra = reg.requires(name)
        if not requires:
            requires, extra = _plugin_requires(spec)
        missing = [m for m in (spec.partition(":")[0], *requires) if not _importable(m)]
        if not missing:
            status = "[green]available[/]"
        else:
            how = f" (pip install 'votabench\\[{extra}]')" if extra else ""  # a bare [ would open rich markup
            status = f"[yellow]not installed: {', '.join(missing)}{how}[/]"
        rows.append((name, spec, status))
    return rows


def list_cmd(
    what: Annotated[str | None, typer.Argument(help=f"One of: {', '.join(SECTIONS)} (default: all).")] = None,
) -> None:
    """Show the benchmark's splits and task types, and the registered policies, judges and backends."""
    from rich.console import Console
    from rich.table import Table

    if what is not None and what not in SECTIONS:
        raise typer.BadParameter(f"{what!r} is not one of: {', '.join(SECTIONS)}", param_hint="WHAT")
    console = Console()
    show = SECTIONS if what is None else (what,)

    if "splits" in show or "types" in show:
        from votabench.data import LABEL_ORDER, SPLITS, TYPE_LABELS, load_episodes

        by_split = {s: load_episodes(s) for s in SPLITS}
        if "splits" in show:
            t = Table(title="Splits", header_style="bold")
            for col in ("split", "episodes", "scenes", "with expert plan", "gymnasium id"):
                t.add_column(col, justify="left" if col in ("split", "gymnasium id") else "right")
            for s, eps in by_split.items():
                t.add_row(
                    s,
                    str(len(eps)),
                    str(len({e.scene for e in eps})),
                    str(sum(e.expert_length is not None for e in eps)),
                    f"VoTaBench/{s.capitalize()}-v0",
                )
            console.print(t)
        if "types" in show:
            t = Table(title="Task types (paper column order)", header_style="bold")
            t.add_column("label")
            t.add_column("ALFRED task type")
            for s in SPLITS:
                t.add_column(s, justify="right")
            t.add_column("mean L* (seen)", justify="right")
            task_of = {label: task for task, label in TYPE_LABELS.items()}
            for label in LABEL_ORDER:
                counts = [sum(e.type_label == label for e in by_split[s]) for s in SPLITS]
                lens = [
                    e.expert_length for e in by_split["seen"] if e.type_label == label and e.expert_length
                ]
                mean = f"{sum(lens) / len(lens):.2f}" if lens else "–"
                t.add_row(label, task_of[label], *map(str, counts), mean)
            console.print(t)

    import votabench.registry as registry

    for section, reg in (
        ("policies", registry.policies),
        ("judges", registry.judges),
        ("backends", registry.backends),
    ):
        if section not in show:
            continue
        t = Table(title=section.capitalize(), header_style="bold")
        t.add_column("name", style="bold")
        t.add_column("target")
        t.add_column("status")
        for row in _registry_rows(reg):
            t.add_row(*row)
        console.print(t)
    if "policies" in show:
        console.print("Any class can be used too: [bold]--policy package.module:Class[/]")
