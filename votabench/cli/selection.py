"""Episode selection options shared by ``eval`` and ``collect``: one spelling, one parser.

``--types heat,cool --types "Heat & Place"`` and ``--episodes id1,id2 --episodes @ids.txt`` mean the same
in every command that selects episodes (the options' help is :class:`votabench.runs.runspec.RunConfig`'s).
"""

from __future__ import annotations

from pathlib import Path

import typer


def split_list(values: list[str] | None) -> list[str] | None:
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


def selected_types(values: list[str] | None) -> list[str] | None:
    """``--types`` as given (repeated, comma-separated) to type labels; None keeps every type."""
    return resolve_types(split_list(values))


def episode_ids(values: list[str] | None) -> list[str] | None:
    """Episode ids, comma-separated or repeated; ``@FILE`` reads one id per line. An id given twice
    counts once (a run of ``A,A,A`` would otherwise never complete)."""
    from votabench.cli.failures import os_message

    ids = []
    for v in split_list(values) or []:
        if v.startswith("@"):
            try:
                text = Path(v[1:]).read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as e:
                why = os_message(e) if isinstance(e, OSError) else f"{v[1:]}: not UTF-8 text"
                raise typer.BadParameter(f"cannot read {v}: {why}", param_hint="--episodes") from None
            ids += [ln.strip() for ln in text.splitlines() if ln.strip()]
        else:
            ids.append(v)
    return list(dict.fromkeys(ids)) or None
