"""The output directory of a collection: data files, images, and the log that makes it resumable.

Layout (the trainer reads every ``*.jsonl`` at the top, so bookkeeping lives in ``collect/``)::

    DIR/sft.jsonl  DIR/action_pairs.jsonl  DIR/state_pairs.jsonl  DIR/images/<episode>/node0003.png
    DIR/collect/manifest.json   what was asked for (policy, judge, backend, search options, versions)
    DIR/collect/episodes.jsonl  one line per finished episode: status, counts, stats, data-file sizes
    DIR/collect/summary.json    totals over all finished episodes

Only the parent process writes. An episode's rows are appended and flushed, then its log line; the
line records the data files' sizes after it. A resumed collection truncates the data files to the
sizes of the last logged episode, so rows of an episode interrupted mid-write are dropped and
rewritten, never duplicated. The log is read as ``eval`` reads ``episodes.jsonl``: a torn last line (a
hard kill mid-write) is cut off, a corrupt complete line stops the resume naming it. One process writes
a collection at a time (``DIR/.lock``, see :mod:`votabench.rundir_lock`).
"""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path
from typing import Any

from votabench_d2po.format import PAIR_FILES, SFT_FILE, DataWriter

from votabench.errors import VotabenchError
from votabench.io import atomic_write_bytes, atomic_write_text
from votabench.records import json_safe
from votabench.redact import scrub
from votabench.rundir_lock import dir_lock
from votabench.runner import read_records
from votabench_treesearch.extract import EpisodeRows, episode_key

DATA_FILES = (SFT_FILE, PAIR_FILES["action"], PAIR_FILES["state"])
META_DIR = "collect"
SCHEMA = "votabench.collect/1"
# Manifest fields that must match for a resumed collection to continue the same data.
_RESUME_KEYS = ("split", "policy", "policy_args", "judge", "judge_args", "backend", "backend_args", "config")


class CollectError(VotabenchError):
    """A collection directory that cannot be written or resumed; the message says what to do."""


class CollectStore:
    def __init__(self, out: str | Path, manifest: dict[str, Any], resume: bool = False) -> None:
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

    def _open(self, manifest: dict[str, Any], resume: bool) -> None:
        existing = self.log_path.exists() or any((self.dir / f).exists() for f in DATA_FILES)
        if existing and not resume:
            raise CollectError(
                f"{self.dir} already holds collected data; pass --resume to continue it, or use a new --out"
            )
        self.meta.mkdir(parents=True, exist_ok=True)
        self.records: list[dict[str, Any]] = []
        if existing:
            self._check_manifest(manifest)
            self.records = self._read_log()
            self._truncate_to_log()
            self._drop_orphan_images()
        (self.meta / "manifest.json").write_text(json.dumps({"schema": SCHEMA, **manifest}, indent=2) + "\n")
        self.writer = DataWriter(self.dir)
        self._log = open(self.log_path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()

    # ------------------------------------------------------------------------------------------ resume
    def _check_manifest(self, manifest: dict[str, Any]) -> None:
        p = self.meta / "manifest.json"
        try:
            old = json.loads(p.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return  # no usable manifest: nothing to compare, the log still decides what is done
        diff = []
        for k in _RESUME_KEYS:
            a, b = old.get(k), manifest.get(k)
            if k not in old or a == b:
                continue
            if isinstance(a, dict) and isinstance(b, dict):  # name the options that changed, not the dicts
                diff += [f"{k}.{s}: was {a.get(s)!r}, now {b.get(s)!r}" for s in sorted(set(a) | set(b))
                         if a.get(s) != b.get(s)]  # fmt: skip
            else:
                diff.append(f"{k}: was {a!r}, now {b!r}")
        if diff:
            detail = "; ".join(diff)
            raise CollectError(
                f"cannot resume {self.dir}: the collection was started with other settings ({detail}). "
                "Use the same options, or a new --out."
            )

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
        p = self.meta / "summary.json"
        atomic_write_text(p, json.dumps(summary, indent=2) + "\n")
        return p

    def close(self) -> None:
        try:
            self.writer.close()
            self._log.close()
        finally:
            self._lock.close()
