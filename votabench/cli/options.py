"""Checks of option values shared by the commands, run before any work starts.

Each raises ``typer.BadParameter`` naming the option and the accepted values, which the entry point
prints as one line (see :mod:`votabench.cli.failures`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import overload
from urllib.parse import urlsplit

import typer


def choice(value: str, choices: Iterable[str], option: str) -> str:
    """``value`` as one of ``choices`` (compared without case): ``Seen`` is ``seen``."""
    choices = list(choices)
    for c in choices:
        if value.strip().lower() == c.lower():
            return c
    raise typer.BadParameter(f"{value!r} is not one of: {', '.join(choices)}", param_hint=option)


def split(value: str, option: str = "--split") -> str:
    from votabench.data.models import SPLITS

    return choice(value, SPLITS, option)


def seconds(value: float | None, option: str, *, zero_means: str | None = None) -> float | None:
    """A duration in seconds: finite and > 0 (or 0 when ``zero_means`` says what 0 does)."""
    if value is None:
        return None
    if math.isfinite(value) and (value > 0 or (value == 0 and zero_means is not None)):
        return value
    accepted = "a number of seconds > 0" + (f", or 0 ({zero_means})" if zero_means else "")
    raise typer.BadParameter(f"{value!r} is not {accepted}", param_hint=option)


@overload
def seed(value: int, option: str = ...) -> int: ...
@overload
def seed(value: None, option: str = ...) -> None: ...
def seed(value: int | None, option: str = "--seed") -> int | None:
    if value is not None and value < 0:
        raise typer.BadParameter(f"{value} is negative; seeds are integers >= 0", param_hint=option)
    return value


def out_dir(path: Path | None, option: str = "--out") -> Path | None:
    """A folder to write into: refused when it is a file or below one (nothing is created here)."""
    if path is None:
        return None
    existing = next((p for p in (path, *path.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        where = "is a file" if existing == path else f"is below {existing}, which is a file"
        raise typer.BadParameter(f"{path} {where}; give a folder", param_hint=option)
    return path


def url(value: str | None, option: str) -> str | None:
    """An http(s) URL with a host, e.g. ``http://localhost:8000/v1``."""
    if value is None:
        return None
    try:
        parts = urlsplit(value)
        parts.port  # noqa: B018 - raises ValueError on a bad port
    except ValueError as e:
        raise typer.BadParameter(f"{value!r} is not a valid URL ({e})", param_hint=option) from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise typer.BadParameter(
            f"{value!r} is not an http(s) URL with a host, e.g. http://localhost:8000/v1", param_hint=option
        )
    return value


def _looks_like_path(value: str) -> bool:
    return value.startswith(("/", "./", "../", "~")) or value in (".", "..") or Path(value).exists()


def model_dir(value: str, option: str = "--model") -> str:
    """A model given as a path must be a checkpoint folder (with config.json), a GGUF file or a folder
    holding one (the hf plugin converts it); a hub id passes through."""
    if not _looks_like_path(value):
        return value
    path = Path(value).expanduser()
    if not path.exists():
        raise typer.BadParameter(f"{value} does not exist; give a checkpoint folder", param_hint=option)
    if not path.is_dir():
        if path.suffix.lower() == ".gguf":
            return value
        raise typer.BadParameter(
            f"{value} is a file; give a checkpoint folder or a .gguf file", param_hint=option
        )
    if not (path / "config.json").is_file() and not any(p.suffix.lower() == ".gguf" for p in path.iterdir()):
        raise typer.BadParameter(
            f"{value} is not a model checkpoint (it has no config.json, nor a .gguf file); give a folder "
            "written by save_pretrained, `votabench train` or `votabench tiny-model`, or a GGUF file",
            param_hint=option,
        )
    return value


def resume_checkpoint(value: str | None, option: str = "--resume") -> str | None:
    """``last`` (the newest checkpoint in --out) or a checkpoint folder."""
    if value is None or value in ("", "last"):
        return value
    if not Path(value).is_dir():
        raise typer.BadParameter(
            f"{value} is not a folder; give 'last' or a checkpoint folder (e.g. OUT/checkpoint-500)",
            param_hint=option,
        )
    return value


def executor(value: str, option: str = "--executor") -> str:
    from votabench.runner.executors import EXECUTORS

    return choice(value, EXECUTORS, option)
