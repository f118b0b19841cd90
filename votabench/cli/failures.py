"""How a command ends on an error: one line on stderr for a user's mistake, a traceback for a bug.

A user's mistake is a bad option value (click's usage errors), a :class:`VotabenchError` raised on
purpose, or an operating-system error about the user's files or machine (a path that is missing, not
writable, a file where a folder is expected, a full disk). Each ends the command with ``error: ...``,
one line, and exit status 2 (usage and votabench errors) or 1 (the file system). Anything else is a
bug and keeps its traceback. ``VOTABENCH_DEBUG=1`` shows the traceback of every error.
"""

from __future__ import annotations

import errno
import os
from typing import Any, TypeGuard

DEBUG_ENV = "VOTABENCH_DEBUG"

# errno values that describe the user's paths or machine, never a bug in votabench, with the words used.
_OS_WORDS = {
    errno.ENOENT: "no such file or directory",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EROFS: "read-only file system",
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EISDIR: "is a directory",
    errno.ENOTDIR: "not a directory (or a part of the path is a file)",
    errno.EEXIST: "already exists",
    errno.ENAMETOOLONG: "file name too long",
    errno.ELOOP: "too many levels of symbolic links",
    errno.ENOTEMPTY: "directory not empty",
}


def debug() -> bool:
    return os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no")


def is_user_os_error(e: BaseException) -> TypeGuard[OSError]:
    """An OSError about the user's paths or machine (see ``_OS_WORDS``), not a network or program error."""
    return isinstance(e, OSError) and e.errno in _OS_WORDS


def os_message(e: OSError) -> str:
    """``PATH: what went wrong`` for an OSError, e.g. ``runs/x/manifest.json: read-only file system``."""
    words = _OS_WORDS.get(e.errno or 0) or (e.strerror or str(e)).lower()
    paths = [str(p) for p in (e.filename, e.filename2) if p is not None]
    msg = f"{' -> '.join(paths)}: {words}" if paths else words
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        msg += " (free some space, then run the command again)"
    return msg


def one_line(text: str) -> str:
    """Text as one line: line breaks become '; ', runs of spaces collapse."""
    parts = [" ".join(ln.split()) for ln in str(text).splitlines()]
    return "; ".join(p for p in parts if p)


def validation_message(e: Any, options: dict[str, str] | None = None) -> str:
    """A pydantic ValidationError in one line, fields named as the options that set them.

    ``options`` maps a top-level field to its option, e.g. ``{"name": "--name"}``.
    """
    parts = []
    for err in e.errors():
        loc = [str(x) for x in err.get("loc", ())]
        where = (options or {}).get(loc[0], ".".join(loc)) if loc else ""
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        parts.append(f"{where}: {msg}" if where else msg)
    return one_line("; ".join(parts))


def describe(e: BaseException) -> tuple[str, int] | None:
    """(message, exit status) of a user error; None for an exception that is a bug."""
    from votabench.errors import VotabenchError

    if isinstance(e, VotabenchError):
        return str(e), 2
    if is_user_os_error(e):
        msg = os_message(e)
        if e.errno in (errno.EACCES, errno.EPERM, errno.EROFS) and _in_data_home(e.filename):
            if _unreadable_file(e.filename):  # another user's data under a strict umask
                msg += (
                    " (a file of votabench's data that this user cannot read: its owner can make it"
                    " readable, or set VOTABENCH_HOME to a folder of your own)"
                )
            else:
                msg += " (votabench keeps its data there: set VOTABENCH_HOME to a writable folder)"
        return msg, 1
    return None


def _unreadable_file(path: Any) -> bool:
    return os.path.isfile(str(path)) and not os.access(str(path), os.R_OK)


def _in_data_home(path: Any) -> bool:
    if path is None:
        return False
    from pathlib import Path

    from votabench.data import paths

    home = paths.home().absolute()
    p = Path(str(path)).absolute()
    return p == home or home in p.parents


def _usage_message(e: Any) -> str:
    msg = one_line(e.format_message()).removeprefix("Invalid value: ")  # no option named: the message does
    ctx = getattr(e, "ctx", None)
    if ctx is not None and ctx.command.get_help_option(ctx) is not None:
        msg += f" (see `{ctx.command_path} --help`)"
    return msg


def _error_classes(name: str) -> tuple[type[BaseException], ...]:
    """A click exception class as typer raises it: typer >= 0.24 vendors click (``typer._click``)."""
    import importlib

    found = []
    for module in ("typer._click.exceptions", "typer.exceptions", "click.exceptions"):
        try:
            cls = getattr(importlib.import_module(module), name, None)
        except ImportError:
            continue
        if isinstance(cls, type) and cls not in found:
            found.append(cls)
    return tuple(found)


def run_app(app: Any, argv: list[str] | None = None) -> int:
    """Run the typer ``app`` on ``argv`` (default ``sys.argv[1:]``) and return the exit status."""
    import typer

    no_args, usage = _error_classes("NoArgsIsHelpError"), _error_classes("UsageError")
    click_error, abort = _error_classes("ClickException"), _error_classes("Abort")

    def fail(msg: str, code: int) -> int:
        from votabench.runs.redact import scrub_text

        typer.echo(f"error: {scrub_text(msg)}", err=True)  # a URL or an echoed key may be in it
        return code

    try:
        rv = app(args=argv, standalone_mode=False)
    except no_args:  # `votabench data` without a command: typer has printed its help
        return 2
    except click_error as e:  # bad option values, missing options, unknown commands
        if debug():
            raise
        # The classes are click's and typer's own copies, found at run time: to mypy e is a BaseException.
        msg = _usage_message(e) if isinstance(e, usage) else one_line(e.format_message())  # type: ignore[attr-defined]
        return fail(msg, int(getattr(e, "exit_code", 2)))
    except abort:
        return fail("aborted", 1)
    except Exception as e:
        found = describe(e)
        if found is None or debug():
            raise
        return fail(*found)
    return rv if isinstance(rv, int) else 0
