"""Small file helpers shared by the data build, the runner and the plugins."""

from __future__ import annotations

import os
import secrets
from pathlib import Path

_TMP_TRIES = 16


def _create_temp(path: Path) -> tuple[int, str]:
    """A new temporary file beside ``path``, opened for writing, with the mode the umask gives (0666 &
    ~umask, as ``open()`` does). ``tempfile.mkstemp`` would make it 0600 whatever the umask, and the
    rename keeps that mode: a colleague sharing the folder could not read what votabench wrote."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    for _ in range(_TMP_TRIES):
        tmp = str(path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path}")


def atomic_write_bytes(path: Path, data: bytes, *, fsync: bool = True) -> None:
    """Write via a temp file in the same folder and rename, so readers never see a partial file. The file
    gets the mode ``open()`` would give it (the umask is honoured)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = _create_temp(path)
    except OSError as e:
        e.filename = str(path)  # name the file being written, not the temporary one
        raise
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError) and e.filename in (None, tmp):
            e.filename = str(path)  # a full disk says nothing of which file it was writing
        raise


def atomic_write_text(path: Path, text: str, *, fsync: bool = True) -> None:
    atomic_write_bytes(path, text.encode("utf-8"), fsync=fsync)
