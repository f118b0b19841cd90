"""Read a training-data directory: every row checked, bad rows skipped and counted (or fatal with ``strict``).

No ML framework here. Lengths are checked later, when rows are tokenized (:mod:`votabench_d2po.encoding`),
and those skips are added to the same :class:`DataReport`.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from votabench.errors import VotabenchError
from votabench.runs.training_data import RowError, check_row

MAX_EXAMPLES = 20  # skipped rows shown by file:line in the report


class DataError(VotabenchError):
    """The data directory is unusable (missing, empty, or a bad row under ``strict``)."""


@dataclass
class Row:
    """One checked row with where it came from (for messages) and its directory (for images)."""

    data: dict[str, Any]
    source: str  # "file.jsonl:line"
    base_dir: Path

    @property
    def kind(self) -> str:
        kind: str = self.data.get("kind", "action")  # check_row allows only KINDS
        return kind

    def image_paths(self) -> list[Path]:
        return [self.base_dir / p for p in self.data.get("images", [])]


@dataclass
class DataReport:
    """What was read, kept and skipped (by reason); written next to the checkpoint and shown by the CLI."""

    files: list[str] = field(default_factory=list)
    read: int = 0
    kept: Counter[str] = field(default_factory=Counter)  # by kind
    skipped: Counter[str] = field(default_factory=Counter)  # by reason
    examples: list[str] = field(default_factory=list)  # "file:line: reason"
    ignored_other_type: int = 0  # SFT rows in a preference run and vice versa (not errors)

    def skip(self, source: str, reason: str, detail: str | None = None) -> None:
        self.skipped[reason] += 1
        if len(self.examples) < MAX_EXAMPLES:
            self.examples.append(f"{source}: {detail or reason}")

    @property
    def n_skipped(self) -> int:
        return sum(self.skipped.values())

    def to_dict(self) -> dict[str, Any]:
        return {
            "files": self.files,
            "read": self.read,
            "kept": dict(self.kept),
            "skipped": dict(self.skipped),
            "examples": self.examples,
            "ignored_other_type": self.ignored_other_type,
        }

    def summary(self) -> str:
        kept = ", ".join(f"{v} {k}" for k, v in sorted(self.kept.items())) or "none"
        s = f"read {self.read} rows from {len(self.files)} file(s); kept {kept}"
        if self.ignored_other_type:
            s += f" ({self.ignored_other_type} rows of another type or kind not used)"
        if self.skipped:
            why = "; ".join(f"{n}× {r}" for r, n in self.skipped.most_common())
            s += f"; skipped {self.n_skipped} ({why})"
        return s


def _reason(e: Exception) -> str:
    # Group messages that name a specific file so the counts are meaningful.
    msg = str(e)
    return "image file not found" if msg.startswith("image file not found") else msg


_KINDS = (
    (stat.S_ISFIFO, "a fifo"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISDIR, "a directory"),
)


def _regular(p: Path) -> Path:
    """``p`` if it is a regular file (a link to one is fine); a fifo, a device or a folder is refused
    before it is opened (reading a fifo would wait for a writer forever)."""
    try:
        mode = p.stat().st_mode
    except OSError as e:
        raise DataError(f"{p}: cannot read ({e.strerror})") from None
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _KINDS if test(mode)), "a special file")
        raise DataError(f"{p} is {kind}, not a regular file; training data are *.jsonl files")
    return p


def data_files(path: str | Path) -> list[Path]:
    """The JSONL files of ``path`` (a file, or a folder's ``*.jsonl``), each a regular file."""
    p = Path(path)
    if not p.exists():
        raise DataError(f"data path not found: {p}")
    if not p.is_dir():
        return [_regular(p)]
    files = sorted(p.glob("*.jsonl"))
    if not files:
        raise DataError(f"no *.jsonl files in {p}")
    return [_regular(f) for f in files]


def _lines(f: Path) -> Iterator[tuple[int, str | None]]:
    """(line number, text) of each line of ``f``; the text is None for a line that is not UTF-8."""
    with open(f, "rb") as fh:
        for lineno, raw in enumerate(fh, 1):
            try:
                yield lineno, raw.decode("utf-8")
            except UnicodeDecodeError:
                yield lineno, None


# Digests already computed in this process, by the files' (path, size, mtime, ctime, inode): build_trainer
# and train each define the run, and a notebook may train twice. A file modified in the last _RACY_NS
# before its hash began is never cached (timestamps are coarse: a same-size rewrite in that window could
# keep its stat), as git does for its index.
_DIGESTS: dict[tuple[tuple[str, int, int, int, int], ...], str] = {}
_RACY_NS = 2_000_000_000
_CHUNK = 1 << 20


def _stat_if_regular(path: Path) -> os.stat_result | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st if stat.S_ISREG(st.st_mode) else None


def data_digest(path: str | Path) -> str:
    """The sha256 of the training data at ``path``: each row file's name, size and bytes (the ``*.jsonl``
    files :func:`data_files` reads), then each file under the ``images/`` folder beside them (path
    relative to that folder's parent), in sorted order. What a resumed training must find again
    (``train --resume`` refuses other data under the same path). Read once, a MiB at a time; only
    regular files are read (a fifo or a device would block or never end; the row reader reports those
    itself); a copy of the same files has the same digest wherever it is."""
    files = data_files(path)
    base = files[0].parent
    images = base / "images"
    found = [(f.name, f) for f in files]
    if images.is_dir():
        found += sorted((p.relative_to(base).as_posix(), p) for p in images.rglob("*"))
    stats = [(name, f, st) for name, f in found if (st := _stat_if_regular(f)) is not None]
    key = tuple((str(f), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino) for _, f, st in stats)
    if key in _DIGESTS:
        return _DIGESTS[key]
    began = time.time_ns()
    h = hashlib.sha256()
    buf = bytearray(_CHUNK)
    view = memoryview(buf)
    for name, f, st in stats:
        h.update(f"{name}\0{st.st_size}\0".encode())
        try:
            with open(f, "rb", buffering=0) as fh:
                while n := fh.readinto(buf):
                    h.update(view[:n])
        except OSError as e:
            raise DataError(f"cannot read {f}: {e.strerror or e}") from None
    digest = h.hexdigest()
    if all(max(st.st_mtime_ns, st.st_ctime_ns) < began - _RACY_NS for _, _, st in stats):
        _DIGESTS[key] = digest
    return digest


def load_rows(
    path: str | Path,
    want: str,
    kinds: tuple[str, ...] = ("action", "state"),
    strict: bool = False,
    report: DataReport | None = None,
) -> tuple[list[Row], DataReport]:
    """Rows of type ``want`` (``"pair"`` or ``"sft"``) and of the given kinds from a file or directory.

    Bad rows (unparsable JSON, missing fields, empty chosen/rejected, a missing image, ...) are skipped
    and counted in the report; with ``strict`` the first one raises :class:`DataError` instead.
    """
    if want not in ("pair", "sft"):
        raise ValueError(f"want must be 'pair' or 'sft', not {want!r}")
    report = report or DataReport()
    rows: list[Row] = []
    for f in data_files(path):
        report.files.append(str(f))
        for lineno, line in _lines(f):
            if line is not None and not line.strip():
                continue
            report.read += 1
            source = f"{f.name}:{lineno}"
            try:
                if line is None:
                    raise RowError("not UTF-8 text")
                obj = json.loads(line)
                typ = check_row(obj, f.parent)
            except json.JSONDecodeError as e:
                err: Exception = RowError(f"invalid JSON ({e.msg})")
            except RecursionError:  # nested deeper than the parser goes: not a row
                err = RowError("invalid JSON (nested too deeply)")
            except RowError as e:
                err = e
            else:
                if typ != want:
                    report.ignored_other_type += 1
                    continue
                row = Row(obj, source, f.parent)
                if row.kind in kinds:
                    rows.append(row)
                    report.kept[row.kind] += 1
                else:
                    report.ignored_other_type += 1
                continue
            if strict:
                raise DataError(f"{f}:{lineno}: {err}") from None
            report.skip(source, _reason(err))
    if not rows:
        raise DataError(
            f"no usable {'preference' if want == 'pair' else 'SFT'} rows of kind {'/'.join(kinds)} "
            f"in {path}; " + report.summary() + (f"; e.g. {report.examples[0]}" if report.examples else "")
        )
    return rows, report
