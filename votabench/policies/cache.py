"""A cache of model calls (``--cache DIR``, ``$VOTABENCH_CACHE``): one SQLite file in WAL mode.

What a model would answer is stored under a key made of everything that decides the answer
(:func:`request_key`): the model's identity (the name a server serves and its base URL without
secrets, or a checkpoint's content hash, :func:`checkpoint_digest`), the full messages (images by
the hash of their content, never their bytes), the generation settings, and for sampled decoding the
index of the draw (:class:`Draws`: the n-th identical sampled request gets the n-th stored answer, so
a re-run reproduces a run's samples without making a second draw the same as the first). Only
answers are stored, as the policy received them (already scrubbed of secrets), with the model's
identity for ``votabench cache stats``; never a request, a header or a key.

Safe under concurrent lanes (one connection per cache, guarded by a lock; the OpenAI client calls it
from its event-loop thread), processes and Ray actors (each opens its own connection; SQLite's WAL
lets readers go on while one writes, and a writer waits up to :data:`BUSY_TIMEOUT_S` for another).
A cache that cannot be read or written never fails a run: the call goes to the model instead
(``errors`` counts it).

The policies that use it (``openai``, ``hf`` and their judges) open :func:`open_active`: the directory
a runner set for the policies it builds (:func:`using`, from ``RunConfig.cache``), else
``$VOTABENCH_CACHE``, else none. Each call they make is recorded in the step's ``policy_meta["calls"]``
with ``cached`` true or false (absent without a cache): :mod:`votabench.scoring.usage` counts them.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sqlite3
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ENV = "VOTABENCH_CACHE"
FILE_NAME = "calls.sqlite"
SCHEMA = 1
BUSY_TIMEOUT_S = 60.0

_active: list[Path] = []  # the directories set by ``using``, innermost last


@contextlib.contextmanager
def using(directory: str | Path | None) -> Iterator[None]:
    """Policies built inside use the cache in ``directory`` (None: leave the choice as it is)."""
    if directory is None:
        yield
        return
    _active.append(Path(directory).expanduser())
    try:
        yield
    finally:
        _active.pop()


def active_dir() -> Path | None:
    """The cache directory policies built now would use: :func:`using`'s, else ``$VOTABENCH_CACHE``."""
    if _active:
        return _active[-1]
    value = os.environ.get(ENV, "").strip()
    return Path(value).expanduser() if value else None


def open_active() -> CallCache | None:
    """The cache of :func:`active_dir`, opened; None when no cache is asked for."""
    where = active_dir()
    return None if where is None else CallCache(where)


# ------------------------------------------------------------------------------------------ keys
def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False, default=str)


def digest(data: bytes | str) -> str:
    return hashlib.sha256(data.encode("utf-8") if isinstance(data, str) else data).hexdigest()


def image_digest(image: Any) -> str:
    """``sha256:<hex>`` of a PIL image's content (mode, size and pixels; not the file it came from)."""
    h = hashlib.sha256(f"{image.mode}:{image.size[0]}x{image.size[1]}:".encode())
    h.update(image.tobytes())
    return "sha256:" + h.hexdigest()


def _without_inline_data(value: Any) -> Any:
    """``value`` with every ``data:`` URL (an inline image) replaced by the hash of its content."""
    if isinstance(value, str):
        return "sha256:" + digest(value) if value.startswith("data:") else value
    if isinstance(value, Mapping):
        return {str(k): _without_inline_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_without_inline_data(v) for v in value]
    return value


def request_key(kind: str, model: Mapping[str, Any], request: Any, settings: Mapping[str, Any]) -> str:
    """The key of one call: ``kind`` (``openai-chat``, ``hf-generate``, ...), the model's identity, the
    request (messages or rendered prompts; inline images by content hash) and the generation settings
    (a None setting is the same as one not given). A sampled call adds its draw index to ``settings``."""
    parts = {
        "schema": SCHEMA,
        "kind": kind,
        "model": dict(model),
        "request": _without_inline_data(request),
        "settings": {k: v for k, v in settings.items() if v is not None},
    }
    return digest(_canonical(parts))


class Draws:
    """The index of each draw of a sampled request: the first identical request is draw 0, the next 1.
    Thread-safe; one per policy (a new run starts again at 0, so it meets the same stored draws)."""

    def __init__(self) -> None:
        self._seen: dict[str, int] = {}
        self._lock = threading.Lock()

    def next(self, base_key: str) -> int:
        with self._lock:
            n = self._seen.get(base_key, 0)
            self._seen[base_key] = n + 1
            return n


# ------------------------------------------------------------------------------------------ the store
@dataclass
class ModelStats:
    kind: str
    model: str
    entries: int
    hits: int


@dataclass
class CacheStats:
    """What ``votabench cache stats`` shows."""

    path: Path
    entries: int = 0
    hits: int = 0  # answers served from the cache, over its lifetime
    size_bytes: int = 0
    by_model: list[ModelStats] = field(default_factory=list)


class CallCache:
    """The SQLite store of one cache directory; counts this process's hits, misses and errors."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory).expanduser()
        self.path = self.directory / FILE_NAME
        self.hits = self.misses = self.errors = 0
        self._lock = threading.Lock()
        self._db: sqlite3.Connection | None = None

    def __repr__(self) -> str:
        return f"CallCache({str(self.directory)!r})"

    def _conn(self) -> sqlite3.Connection:
        if self._db is None:
            self.directory.mkdir(parents=True, exist_ok=True)
            db = sqlite3.connect(
                self.path, timeout=BUSY_TIMEOUT_S, check_same_thread=False, isolation_level=None
            )
            db.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            db.execute("PRAGMA journal_mode = WAL")
            db.execute("PRAGMA synchronous = NORMAL")
            db.execute(
                "CREATE TABLE IF NOT EXISTS calls (key TEXT PRIMARY KEY, kind TEXT NOT NULL, "
                "model TEXT NOT NULL, value TEXT NOT NULL, created REAL NOT NULL, hits INTEGER NOT NULL)"
            )
            db.execute(
                "CREATE TABLE IF NOT EXISTS files (path TEXT PRIMARY KEY, size INTEGER NOT NULL, "
                "mtime_ns INTEGER NOT NULL, sha256 TEXT NOT NULL)"
            )
            self._db = db
        return self._db

    def get(self, key: str) -> dict[str, Any] | None:
        """The stored answer of ``key`` (counted as a hit), or None (a miss)."""
        try:
            with self._lock:
                db = self._conn()
                row = db.execute("SELECT value FROM calls WHERE key = ?", (key,)).fetchone()
                if row is not None:
                    db.execute("UPDATE calls SET hits = hits + 1 WHERE key = ?", (key,))
        except (sqlite3.Error, OSError):
            self.errors += 1
            row = None
        try:
            value = None if row is None else json.loads(row[0])
        except ValueError:
            value = None
        if isinstance(value, dict):
            self.hits += 1
            return value
        self.misses += 1
        return None

    def put(self, key: str, value: Mapping[str, Any], *, kind: str, model: str) -> None:
        """Store the answer of ``key`` (a later identical answer replaces it)."""
        try:
            with self._lock:
                self._conn().execute(
                    "INSERT OR REPLACE INTO calls (key, kind, model, value, created, hits) "
                    "VALUES (?, ?, ?, ?, ?, 0)",
                    (key, kind, model, _canonical(dict(value)), time.time()),
                )
        except (sqlite3.Error, OSError):
            self.errors += 1

    def file_digest(self, path: Path) -> str:
        """sha256 of a file's content, remembered by path, size and modification time (a checkpoint's
        weights are hashed once, not on every run)."""
        st = path.stat()
        where = str(path.resolve())
        try:
            with self._lock:
                row = (
                    self._conn()
                    .execute(
                        "SELECT sha256 FROM files WHERE path = ? AND size = ? AND mtime_ns = ?",
                        (where, st.st_size, st.st_mtime_ns),
                    )
                    .fetchone()
                )
        except (sqlite3.Error, OSError):
            row = None
        if row is not None:
            return str(row[0])
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        value = h.hexdigest()
        with contextlib.suppress(sqlite3.Error, OSError), self._lock:
            self._conn().execute(
                "INSERT OR REPLACE INTO files (path, size, mtime_ns, sha256) VALUES (?, ?, ?, ?)",
                (where, st.st_size, st.st_mtime_ns, value),
            )
        return value

    def counts(self) -> dict[str, int]:
        return {"hits": self.hits, "misses": self.misses, "errors": self.errors}

    def stats(self) -> CacheStats:
        out = CacheStats(self.path)
        if not self.path.exists():
            return out
        with self._lock:
            db = self._conn()
            rows = db.execute(
                "SELECT kind, model, COUNT(*), SUM(hits) FROM calls GROUP BY kind, model ORDER BY kind, model"
            ).fetchall()
        out.by_model = [ModelStats(k, m, int(n), int(h or 0)) for k, m, n, h in rows]
        out.entries = sum(m.entries for m in out.by_model)
        out.hits = sum(m.hits for m in out.by_model)
        out.size_bytes = sum(p.stat().st_size for p in self.directory.glob(FILE_NAME + "*") if p.is_file())
        return out

    def clear(self, model: str | None = None) -> int:
        """Delete the stored answers (of ``model`` only, when given; it matches the model column as
        ``stats`` shows it); returns how many went."""
        if not self.path.exists():
            return 0
        with self._lock:
            db = self._conn()
            if model is None:
                n = db.execute("DELETE FROM calls").rowcount
                db.execute("DELETE FROM files")
            else:
                n = db.execute("DELETE FROM calls WHERE model = ?", (model,)).rowcount
            db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        if model is None:
            with self._lock:
                self._conn().execute("VACUUM")
        return int(n)

    def close(self) -> None:
        with self._lock:
            if self._db is not None:
                self._db.close()
                self._db = None


def checkpoint_digest(directory: Path, cache: CallCache) -> str:
    """The content hash of a checkpoint directory: every file's path (relative) and content hash."""
    h = hashlib.sha256()
    for p in sorted(q for q in directory.rglob("*") if q.is_file()):
        rel = p.relative_to(directory).as_posix()
        if rel.startswith(".") or "/." in rel:  # hub cache locks and hidden bookkeeping files
            continue
        h.update(f"{rel}\0{cache.file_digest(p)}\n".encode())
    return h.hexdigest()
