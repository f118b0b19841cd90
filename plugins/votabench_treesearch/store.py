"""The output directory of a collection: data files, images, and the log that makes it resumable.

Layout (the trainer reads every ``*.jsonl`` at the top, so bookkeeping lives in ``collect/``)::

    DIR/sft.jsonl  DIR/action_pairs.jsonl  DIR/state_pairs.jsonl  DIR/images/<episode>/node0003.png
    DIR/collect/manifest.json   what was asked for: a CollectManifest (policy, judge, backend, search options)
    DIR/collect/episodes.jsonl  one line per finished episode: status, counts, stats, data-file sizes
    DIR/collect/summary.json    totals over all finished episodes (a CollectSummary)

Only the parent process writes. An episode's rows are appended and flushed, then its log line; the
line records the data files' sizes after it. A resumed collection truncates the data files to the
sizes of the last logged episode, so rows of an episode interrupted mid-write are dropped and
rewritten, never duplicated. The log is read as ``eval`` reads ``episodes.jsonl``: a torn last line (a
hard kill mid-write) is cut off, a corrupt complete line stops the resume naming it. One process writes
a collection at a time (``DIR/.lock``, see :mod:`votabench.runs.rundir_lock`).
"""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from votabench.errors import VotabenchError
from votabench.io import atomic_write_bytes, atomic_write_text
from votabench.runner import read_records
from votabench.runs.records import Manifest, check_resume, json_safe
from votabench.runs.redact import scrub
from votabench.runs.rundir import RunDirError, read_manifest_file, read_summary_file
from votabench.runs.rundir_lock import dir_lock
from votabench.runs.training_data import PAIR_FILES, SFT_FILE, DataWriter
from votabench.wording import opt
from votabench_treesearch.config import CollectConfig
from votabench_treesearch.extract import EpisodeRows, episode_key

DATA_FILES = (SFT_FILE, PAIR_FILES["action"], PAIR_FILES["state"])
META_DIR = "collect"
MANIFEST = "manifest.json"
SUMMARY = "summary.json"


class CollectError(VotabenchError):
    """A collection directory that cannot be written or resumed; the message says what to do."""


class CollectManifest(Manifest[CollectConfig]):
    """``collect/manifest.json``: the collection's :class:`CollectConfig` (options without secrets)."""

    stage: Literal["collect"] = "collect"


class CollectSummary(BaseModel):
    """``collect/summary.json``: totals over the collection's finished episodes (of this selection)."""

    model_config = ConfigDict(extra="allow")

    n_episodes: int = 0
    n_success: int = 0
    success_rate: float = 0.0
    status: dict[str, int] = Field(default_factory=dict, description="episodes per status")
    by_type: dict[str, dict[str, int]] = Field(
        default_factory=dict, description="n and success per task type"
    )
    n_sft: int = 0
    n_action_pairs: int = 0
    n_state_pairs: int = 0
    action_pairs_per_episode: float = Field(default=0.0, description="per solved episode")
    state_pairs_per_episode: float = Field(default=0.0, description="per solved episode")
    mean_path_length: float = Field(default=0.0, description="of the solved episodes' paths")
    nodes: int = 0
    nodes_per_episode: float = 0.0
    candidates: int = 0
    judge_calls: int = 0
    time_s: dict[str, float] = Field(default_factory=dict, description="search, env, policy, judge, other")
    nodes_per_search_second: float = 0.0
    wall_s: float | None = None
    errors: list[dict[str, Any]] = Field(default_factory=list, description="episode_id and error")
    workers: int | None = None
    interrupted: bool = False


def read_collect_manifest(out: str | Path) -> CollectManifest | None:
    """A collection's manifest through the one reader (an older layout migrated); None when it has none."""
    return read_manifest_file(Path(out) / META_DIR / MANIFEST, CollectManifest)


def read_collect_summary(out: str | Path) -> CollectSummary | None:
    """A collection's summary through the one reader; None when it has none."""
    return read_summary_file(Path(out) / META_DIR / SUMMARY, CollectSummary, "collection summary")


class CollectStore:
    def __init__(self, out: str | Path, manifest: CollectManifest, resume: bool = False) -> None:
        self.dir = Path(out)
        self.meta = self.dir / META_DIR
        self.log_path = self.meta / "episodes.jsonl"
        self._lock = contextlib.ExitStack()
        self._lock.enter_context(dir_lock(self.dir, "collect"))  # refuses a second writer, names the first
        try:
            self._open(manifest, resume)
        except BaseException:
            self._lock.close()
            raise

    def _open(self, manifest: CollectManifest, resume: bool) -> None:
        existing = self.log_path.exists() or any((self.dir / f).exists() for f in DATA_FILES)
        if existing and not resume:
            raise CollectError(
                f"{self.dir} already holds collected data; pass {opt('--resume', 'resume=True')} to continue "
                f"it, or use a new {opt('--out', 'output folder')}"
            )
        self.meta.mkdir(parents=True, exist_ok=True)
        self.records: list[dict[str, Any]] = []
        if existing:
            old = self._check_manifest(manifest)
            if old is not None:  # the same collection, continued: it began when it was first started
                manifest = manifest.model_copy(update={"created_at": old.created_at})
            self.records = self._read_log()
            self._truncate_to_log()
            self._drop_orphan_images()
        atomic_write_text(self.meta / MANIFEST, manifest.model_dump_json(indent=2) + "\n")
        self.writer = DataWriter(self.dir)
        self._log = open(self.log_path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()

    # ------------------------------------------------------------------------------------------ resume
    def _check_manifest(self, manifest: CollectManifest) -> CollectManifest | None:
        """The recorded manifest, refused when ``manifest`` changes what it records; None when there is
        no usable one (nothing to compare: the log still decides what is done)."""
        try:
            old = read_collect_manifest(self.dir)
        except RunDirError:
            return None
        if old is not None:
            hint = f"use the same options, or a new {opt('--out', 'output folder')}"
            check_resume(old, manifest, self.dir, error=CollectError, hint=hint)
        return old

    def _read_log(self) -> list[dict[str, Any]]:
        # eval's reader and repair policy: only an unterminated last line is a torn write (cut off);
        # a corrupt complete line is refused with its number, never silently cut with all that follows.
        try:
            records = read_records(self.log_path, repair=True)
        except VotabenchError as e:
            raise CollectError(str(e)) from None
        for i, r in enumerate(records):
            if not isinstance(r.get("offsets"), dict):
                raise CollectError(
                    f"{self.log_path}: record {i + 1} ({r['episode_id']!r}) has no data-file offsets; "
                    "move it aside to resume"
                )
        return records

    def _truncate_to_log(self) -> None:
        sizes = self.records[-1]["offsets"] if self.records else {}
        for f in DATA_FILES:
            p = self.dir / f
            if p.exists() and p.stat().st_size > sizes.get(f, 0):
                with open(p, "r+b") as fh:
                    fh.truncate(sizes.get(f, 0))

    def _drop_orphan_images(self) -> None:
        img = self.dir / "images"
        if not img.is_dir():
            return
        keep = {episode_key(r["episode_id"]) for r in self.records}
        for d in img.iterdir():
            if d.is_dir() and d.name not in keep:
                shutil.rmtree(d)  # images of an episode interrupted before its log line

    # ------------------------------------------------------------------------------------------- write
    def done_ids(self) -> set[str]:
        return {r["episode_id"] for r in self.records}

    def write(self, rows: EpisodeRows, record: dict[str, Any]) -> dict[str, Any]:
        """Write one episode's images and rows, then its log line (the commit point)."""
        for rel, data in rows.images.items():
            p = self.dir / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(p, data, fsync=False)
        for row in (*rows.sft, *rows.action, *rows.state):
            self.writer.write(row)  # validates against the trainer's format, then appends and flushes
        record = {
            **json_safe(record),  # one odd value (a numpy number, a lone surrogate) must not stop the run
            "offsets": {
                f: (self.dir / f).stat().st_size if (self.dir / f).exists() else 0 for f in DATA_FILES
            },
        }
        record = scrub(record)  # an error line may quote a server that echoed an API key
        self._log.write(json.dumps(record, ensure_ascii=False) + "\n")
        self._log.flush()
        self.records.append(record)
        return record

    def write_summary(self, summary: dict[str, Any]) -> Path:
        """Write ``summary`` (checked as a :class:`CollectSummary`) as ``collect/summary.json``."""
        p = self.meta / SUMMARY
        typed = CollectSummary.model_validate(summary)
        atomic_write_text(p, json.dumps(typed.model_dump(mode="json", exclude_unset=True), indent=2) + "\n")
        return p

    def close(self) -> None:
        try:
            self.writer.close()
            self._log.close()
        finally:
            self._lock.close()
