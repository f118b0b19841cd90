"""One writer per output directory: an exclusive ``flock`` on ``DIR/.lock`` for eval, collect and train.

Two processes appending to one ``episodes.jsonl`` (two evals on one ``--out``, or a ``--resume`` started
while the first run still goes) duplicate episodes and interleave records. The lock is advisory and held
by an open file description, so the kernel drops it when the holder dies, however it dies: a stale
``.lock`` file left by a killed run locks nothing. The file keeps the holder's pid and command for the
refusal message; it is never deleted (deleting it would let a newcomer lock a fresh inode while a
waiting process still locks the old one).

Where ``fcntl`` is missing (Windows) the lock is a no-op.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from votabench.errors import VotabenchError
from votabench.wording import opt

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]  # Windows: no fcntl, the lock is a no-op (module docstring)

LOCK_NAME = ".lock"


class DirectoryLockedError(VotabenchError):
    """Another process writes this directory; the message names its pid."""


def _holder(path: Path) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return "another process"
    pid, _, what = text.partition(" ")
    return f"{what or 'a votabench command'} (pid {pid})" if pid.isdigit() else "another process"


@contextlib.contextmanager
def dir_lock(directory: str | Path, what: str) -> Iterator[Path]:
    """Hold the exclusive lock of ``directory`` (created if needed) while the block runs.

    ``what`` names the holder in the file (``eval``, ``collect``, ``train``). A second writer gets
    :class:`DirectoryLockedError` at once: it does not wait.
    """
    directory = Path(directory)
    path = directory / LOCK_NAME
    # A folder that cannot be made or written (read-only, full, a file in the way) raises its OSError,
    # which the CLI words as one line naming the path.
    directory.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)  # & ~umask
    try:
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise DirectoryLockedError(
                    f"{directory} is in use by {_holder(path)}; wait for it to finish or choose another "
                    f"{opt('--out', 'folder')}"
                ) from None
        data = f"{os.getpid()} {what}\n".encode()
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, data)
        os.ftruncate(fd, len(data))  # after the write: a refused reader never sees an empty file
        yield path
    finally:
        os.close(fd)  # closing the last descriptor releases the flock


def check_unlocked(directory: str | Path) -> None:
    """Raise :class:`DirectoryLockedError` if another process holds ``directory``'s lock; create nothing.

    A first look before a run builds its policy, so that a second writer hears "in use" at once."""
    path = Path(directory) / LOCK_NAME
    if fcntl is None or not path.is_file():
        return
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return  # unreadable: the real lock attempt reports it
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        raise DirectoryLockedError(
            f"{directory} is in use by {_holder(path)}; wait for it to finish or choose another "
            f"{opt('--out', 'folder')}"
        ) from None
    finally:
        os.close(fd)
