"""The run directory as the runner writes it: manifest, appended records, summary, resume.

Reading records for analysis goes through :func:`votabench.runs.rundir.read_run` (the project's one reader);
the resume path first repairs a torn tail here (a writer's job), then reads through it too.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from votabench.io import atomic_write_bytes, atomic_write_text
from votabench.runner.config import RunError
from votabench.runs.records import EpisodeRecord, RunManifest, RunSummary, encode_record
from votabench.wording import opt

MANIFEST = "manifest.json"
EPISODES = "episodes.jsonl"
SUMMARY = "summary.json"
RETRIED = "retried.jsonl"  # infra-error records that a resume replaced, kept for the record


def read_records(path: Path, *, repair: bool = False) -> list[dict[str, Any]]:
    """The records of an ``episodes.jsonl``.

    Each record is written as one line in one write, so a hard kill can only leave an unterminated
    partial last line: it is ignored (and cut off when ``repair``). A corrupt complete line is an error
    that names it, never silently dropped.
    """
    if not path.exists():
        return []
    data = path.read_bytes()
    *complete, tail = data.split(b"\n")  # tail: bytes after the last newline (b"" when none)
    records: list[dict[str, Any]] = []
    for i, line in enumerate(complete):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except ValueError as e:
            raise RunError(f"{path}: line {i + 1} is corrupt ({e}); move it aside to resume") from None
        if not isinstance(rec, dict) or "episode_id" not in rec:
            raise RunError(f"{path}: line {i + 1} is not an episode record")
        records.append(rec)
    if tail.strip() and repair:
        with open(path, "r+b") as fh:
            fh.truncate(len(data) - len(tail))
    return records


class RunDir:
    """The files of one run: manifest, appended episode records, summary.

    Every record is written and flushed at once, so a killed process loses nothing already finished.
    ``fsync`` (which protects against a power loss, and costs milliseconds on many disks) runs at most
    every ``fsync_interval`` seconds and when the run closes.
    """

    def __init__(self, path: Path, fsync_interval: float = 1.0) -> None:
        self.path = Path(path)
        self.fsync_interval = fsync_interval
        self._fh: Any = None
        self._synced = 0.0

    @property
    def manifest_path(self) -> Path:
        return self.path / MANIFEST

    @property
    def episodes_path(self) -> Path:
        return self.path / EPISODES

    @property
    def summary_path(self) -> Path:
        return self.path / SUMMARY

    def read_manifest(self) -> RunManifest | None:
        """The manifest, through the one reader (an older layout migrated)."""
        from votabench.runs.rundir import RunDirError, read_manifest

        try:
            return read_manifest(self.path)
        except RunDirError as e:
            raise RunError(str(e)) from None

    def write_manifest(self, manifest: RunManifest) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.manifest_path, manifest.model_dump_json(indent=2) + "\n")

    def append(self, record: EpisodeRecord) -> EpisodeRecord:
        """Append one record; return what was written (a stub if ``record`` could not be encoded)."""
        line, record = encode_record(record)
        if self._fh is None:
            self._fh = open(self.episodes_path, "a", encoding="utf-8")  # noqa: SIM115 - held for the run
        self._fh.write(line + "\n")
        self._fh.flush()
        now = time.monotonic()
        if now - self._synced >= self.fsync_interval:
            os.fsync(self._fh.fileno())
            self._synced = now
        return record

    def set_aside_retryable(self) -> int:
        """Move the infra-error records out of ``episodes.jsonl`` (into ``retried.jsonl``), so that their
        episodes run again and the file keeps one record per episode. Returns how many were moved."""
        lines = self.episodes_path.read_bytes().splitlines(keepends=True)
        keep: list[bytes] = []
        moved: list[bytes] = []
        for line in lines:
            try:
                retry = json.loads(line).get("error_kind") == "infra" if line.strip() else False
            except ValueError:  # read_records has vetted every complete line; keep anything else as is
                retry = False
            (moved if retry else keep).append(line)
        if moved:
            with open(self.path / RETRIED, "ab") as fh:
                fh.writelines(moved)
                fh.flush()
                os.fsync(fh.fileno())
            atomic_write_bytes(self.episodes_path, b"".join(keep))
        return len(moved)

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None

    def write_summary(self, summary: RunSummary) -> None:
        text = summary.to_json()
        with contextlib.suppress(OSError):
            if self.summary_path.read_text(encoding="utf-8") == text:
                return  # unchanged (a finished run resumed): nothing to write, even in a read-only folder
        atomic_write_text(self.summary_path, text)


def read_resumable(rd: RunDir) -> list[EpisodeRecord]:
    """The records a resume keeps: the torn tail of a hard kill cut off (:func:`read_records` with
    ``repair``, which also refuses a corrupt complete line, naming it), then read through the project's one
    reader, :func:`votabench.runs.rundir.read_run` (duplicates: the last record of an id wins)."""
    from votabench.runs.rundir import RunDirError, read_run

    read_records(rd.episodes_path, repair=True)
    try:
        return read_run(rd.path, strict=True).records
    except RunDirError as e:
        raise RunError(f"{e}; move the line aside to resume") from None


def _check_new_run_dir(rd: RunDir) -> None:
    """Refuse to start a new run in a file, below a file, or in a folder of other files."""
    path = rd.path
    existing = next((p for p in (path, *path.parents) if p.exists()), Path("."))
    if existing.exists() and not existing.is_dir():
        what = "is a file" if existing == path else f"is below {existing}, which is a file"
        raise RunError(f"{path} {what}, not a run directory; choose another {opt('--out', 'one')}")
    if existing == path and rd.read_manifest() is None:
        others = sorted(p.name for p in path.iterdir() if not p.name.startswith("."))
        if others:
            raise RunError(
                f"{path} is not empty ({len(others)} entries, e.g. {others[0]!r}) and holds no "
                f"votabench run; choose a new or empty {opt('--out', 'run directory')}"
            )


def _missing_folders(path: Path) -> list[Path]:
    """``path`` and its parents that do not exist yet, innermost first."""
    out = []
    while not path.exists() and path != path.parent:
        out.append(path)
        path = path.parent
    return out


def default_out_dir(policy: str, split: str) -> Path:
    slug = "".join(c if c.isalnum() or c in "-_" else "-" for c in policy.rsplit(":", 1)[-1]).strip("-")
    return Path("runs") / f"{slug or 'policy'}-{split}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
