"""Reading a run directory: one read-only loader, one policy for damaged files.

A run directory (written by :mod:`votabench.runner`) holds ``manifest.json``, ``episodes.jsonl`` and
``summary.json``. :func:`read_run` returns its manifest, its episode records and the problems it met,
under one policy (docs/metrics.md, "Reading a run directory"):

* **A torn last line** (bytes after the last newline: a run killed mid-write) is skipped and listed as a
  ``torn_tail`` problem; it is never an error, since a record is only written whole, with its newline.
* **A damaged complete line** (not JSON, not an object, or not a valid :class:`EpisodeRecord`) is an
  error naming ``file:line`` when ``strict`` (the default: analysis must not quietly lose an episode
  from a denominator); with ``strict=False`` it is skipped and listed (``corrupt`` / ``invalid``).
* **Duplicate episode ids** (a record written again, e.g. by an older resume) keep the *last* record, at
  the position of the first, exactly as :func:`votabench.scoring.metrics.dedupe` (and so ``summary.json``)
  counts them; each repeat is listed as a ``duplicate`` problem, never an error.
* **Record versions**: a record of a newer schema than this votabench is an error (it cannot be read
  faithfully); older versions go through :data:`MIGRATIONS` (1 → 2 added the optional ``error_kind``).
* **The manifest** must exist and validate, unless ``require_manifest=False`` (then it may be None and
  its absence is a ``no_manifest`` problem). Every stage's manifest (eval's, a collection's, a
  training's) is read here, by :func:`read_manifest_file`: an older layout is migrated to this
  votabench's (:func:`migrate_manifest`), one of a newer votabench is an error.
* **The summary** (``summary.json``) reads as a :class:`~votabench.runs.records.RunSummary`.

This module only reads: it never repairs or rewrites a file (the runner's resume does that itself).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple, TypeVar

from pydantic import BaseModel, ValidationError

from votabench.errors import VotabenchError
from votabench.runs.records import (
    MANIFEST_VERSION,
    SCHEMA_VERSION,
    EpisodeRecord,
    Manifest,
    RunManifest,
    RunSummary,
    Stage,
)

MANIFEST = "manifest.json"
EPISODES = "episodes.jsonl"
SUMMARY = "summary.json"

ProblemKind = Literal["torn_tail", "corrupt", "invalid", "duplicate", "no_manifest"]

# schema version -> a function that turns a record dict of that version into one of the next version.
MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {
    1: lambda rec: {**rec, "schema_version": 2},  # schema 2 added the optional ``error_kind``
}


class RunDirError(VotabenchError):
    """A run directory that cannot be read (missing, not a run, a damaged line in strict mode)."""


@dataclass(frozen=True)
class Problem:
    """Something :func:`read_run` skipped or resolved, with where it was (1-based line, or None)."""

    kind: ProblemKind
    line: int | None
    message: str

    def __str__(self) -> str:
        where = f"{EPISODES}:{self.line}: " if self.line is not None else ""
        return f"{where}{self.message}"


class RunContents(NamedTuple):
    """What :func:`read_run` returns; unpacks as ``manifest, records, problems``."""

    manifest: RunManifest | None
    records: list[EpisodeRecord]
    problems: list[Problem]

    @property
    def n_duplicates(self) -> int:
        return sum(p.kind == "duplicate" for p in self.problems)


def _lines(data: bytes) -> Iterator[tuple[int, bytes, bool]]:
    """(1-based line number, line, is the unterminated tail) for the non-blank lines of ``data``."""
    *complete, tail = data.split(b"\n")
    for i, line in enumerate(complete, 1):
        if line.strip():
            yield i, line, False
    if tail.strip():
        yield len(complete) + 1, tail, True


def _migrate(obj: dict[str, Any]) -> dict[str, Any]:
    version = obj.get("schema_version", SCHEMA_VERSION)
    if not isinstance(version, int) or version > SCHEMA_VERSION:
        raise ValueError(f"schema version {version!r} is newer than this votabench's ({SCHEMA_VERSION})")
    while version < SCHEMA_VERSION:
        step = MIGRATIONS.get(version)
        if step is None:
            raise ValueError(f"no migration from record schema version {version}")
        obj = step(obj)
        version = obj["schema_version"]
    return obj


def record_from(obj: Mapping[str, Any] | EpisodeRecord) -> EpisodeRecord:
    """An episode record from a decoded JSON object (an older version migrated, as for a line of
    ``episodes.jsonl``); an :class:`EpisodeRecord` is returned as it is. Raises ``ValueError`` (pydantic's
    ``ValidationError`` included) when it is not a valid record."""
    if isinstance(obj, EpisodeRecord):
        return obj
    return EpisodeRecord.model_validate(_migrate(dict(obj)))


def _parse(line: bytes) -> tuple[EpisodeRecord | None, ProblemKind, str]:
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError as e:
        return None, "corrupt", f"not UTF-8 text (byte {line[e.start]:#04x})"
    try:
        obj = json.loads(text)
    except ValueError as e:
        return None, "corrupt", f"not JSON ({e})"
    if not isinstance(obj, dict) or "episode_id" not in obj:
        return None, "invalid", "not an episode record (no episode_id)"
    try:
        return EpisodeRecord.model_validate(_migrate(obj)), "invalid", ""
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        return None, "invalid", f"not a valid episode record ({where}: {err['msg']})"
    except ValueError as e:
        return None, "invalid", f"not a readable episode record ({e})"


# ------------------------------------------------------------------------------------------ manifests
M = TypeVar("M", bound=Manifest[Any])
S = TypeVar("S", bound=BaseModel)
_WHAT: dict[Stage, str] = {"eval": "run", "collect": "collection", "train": "training"}
_EVAL_TOP = ("policy", "policy_args", "backend", "rules", "observation", "seed", "split")
_COLLECT_TOP = (
    "split", "policy", "policy_args", "judge", "judge_args", "backend", "backend_args", "workers",
    "episode_batch", "executor",
)  # fmt: skip
_TRAIN_TOP = ("method", "base_model", "data")


def _eval_v2(d: dict[str, Any]) -> dict[str, Any]:
    """Manifest versions 1-2 of eval: the run's identity at the top, the rest of its RunConfig (observation,
    seed and split again) under ``config``; the top-level values are the ones readers used."""
    config = {**(d.get("config") or {}), **{k: d[k] for k in _EVAL_TOP if k in d}}
    rest = {k: v for k, v in d.items() if k not in (*_EVAL_TOP, "config")}
    return {**rest, "schema_version": MANIFEST_VERSION, "stage": "eval", "config": config}


def _collect_v1(d: dict[str, Any]) -> dict[str, Any]:
    """``votabench.collect/1``: the parts and the split at the top, the search's options under ``config``,
    the votabench version beside them."""
    config = {**(d.get("config") or {}), **{k: d[k] for k in _COLLECT_TOP if k in d}}
    rest = {k: v for k, v in d.items() if k not in (*_COLLECT_TOP, "config", "schema", "votabench_version")}
    packages = {"votabench": str(d["votabench_version"])} if "votabench_version" in d else {}
    return {
        "created_at": None, **rest, "schema_version": MANIFEST_VERSION, "stage": "collect",
        "config": config, "packages": packages,
    }  # fmt: skip


def _train_v0(d: dict[str, Any]) -> dict[str, Any]:
    """The unversioned training run file: method, base model and data at the top, the options under
    ``config``, the run's status and report beside them."""
    config = {**{k: d[k] for k in _TRAIN_TOP if k in d}, "options": d.get("config") or {}}
    rest = {k: v for k, v in d.items() if k not in (*_TRAIN_TOP, "config")}
    return {
        "created_at": None,
        **rest,
        "schema_version": MANIFEST_VERSION,
        "stage": "train",
        "config": config,
    }


_LEGACY: dict[Stage, Callable[[dict[str, Any]], dict[str, Any]]] = {
    "eval": _eval_v2,
    "collect": _collect_v1,
    "train": _train_v0,
}


def migrate_manifest(data: dict[str, Any], stage: Stage) -> tuple[dict[str, Any], bool]:
    """``data`` (a manifest of ``stage`` as JSON) in this votabench's layout, and whether it was older.
    Raises ``ValueError`` for a manifest of another stage or of a newer votabench."""
    found = data.get("stage")
    if found is None:  # every older layout: the stage's own
        return _LEGACY[stage](data), True
    if found != stage:
        raise ValueError(f"it is a {found} manifest, not a {stage} one")
    version = data.get("schema_version", MANIFEST_VERSION)
    if not isinstance(version, int) or isinstance(version, bool):
        raise ValueError(f"schema_version {version!r} is not a version number")
    if version > MANIFEST_VERSION:
        raise ValueError(f"manifest schema {version} is newer than this votabench's ({MANIFEST_VERSION})")
    return data, False


def manifest_from(data: Any, model: type[M]) -> M:
    """A manifest of ``model``'s stage from decoded JSON, an older layout migrated. Raises ``ValueError``
    (pydantic's ``ValidationError`` included) naming the first problem when it is not one."""
    if not isinstance(data, dict):
        raise ValueError("not a JSON object")
    stage: Stage = model.model_fields["stage"].default
    migrated, older = migrate_manifest(data, stage)
    try:
        manifest = model.model_validate(migrated)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        raise ValueError(f"{where}: {err['msg']}" if where else err["msg"]) from None
    except VotabenchError as e:  # the spec's own checks (a RunConfig's, a SearchConfig's)
        raise ValueError(str(e)) from None
    manifest._migrated = older
    return manifest


def read_manifest_file(path: Path, model: type[M]) -> M | None:
    """The manifest in ``path`` (of ``model``'s stage; older layouts migrated); None when there is none;
    an error naming the file when it is not valid."""
    what = _WHAT[model.model_fields["stage"].default]
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as e:
        raise RunDirError(f"{path} cannot be read ({e})") from None
    try:
        return manifest_from(json.loads(text), model)
    except ValueError as e:
        raise RunDirError(f"{path} is not a valid {what} manifest ({e})") from None


def read_manifest(run_dir: Path) -> RunManifest | None:
    """The run's manifest; None when there is none; an error naming the file when it is not valid."""
    return read_manifest_file(Path(run_dir) / MANIFEST, RunManifest)


def read_manifest_data(run_dir: Path) -> dict[str, Any]:
    """The run's manifest as plain JSON, not validated ({} when there is none), in this votabench's layout
    (the run's settings under ``config``): for tools that only show what a manifest says (``votabench
    report``), so a hand-made or older manifest still reads."""
    path = Path(run_dir) / MANIFEST
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (ValueError, UnicodeDecodeError) as e:
        raise RunDirError(f"{path} is not valid JSON ({e})") from None
    except OSError as e:
        raise RunDirError(f"{path} cannot be read ({e})") from None
    if not isinstance(data, dict):
        raise RunDirError(f"{path} is not a run manifest (a JSON object)")
    try:
        return migrate_manifest(data, "eval")[0]
    except ValueError as e:
        raise RunDirError(f"{path} is not a run manifest ({e})") from None


# -------------------------------------------------------------------------------------------- summary
def read_summary(run_dir: Path) -> RunSummary | None:
    """The run's ``summary.json`` as written by the runner, or None when there is none."""
    return read_summary_file(Path(run_dir) / SUMMARY, RunSummary)


def read_summary_file(path: Path, model: type[S], what: str = "run summary") -> S | None:
    """The summary in ``path`` as a ``model`` (a stage's summary: eval's, a collection's); None when
    there is none; an error naming the file and the first bad field when it is not one."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        return None
    except (ValueError, UnicodeDecodeError) as e:
        raise RunDirError(f"{path} is not valid JSON ({e})") from None
    except OSError as e:
        raise RunDirError(f"{path} cannot be read ({e})") from None
    if not isinstance(data, dict):
        raise RunDirError(f"{path} is not a {what} (a JSON object)")
    try:
        return model.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        raise RunDirError(f"{path} is not a valid {what} ({where}: {err['msg']})") from None


def _check_run_dir(run_dir: Path) -> Path:
    epath = run_dir / EPISODES
    if not run_dir.is_dir():
        raise RunDirError(f"{run_dir} is not a directory (expected a run directory from `votabench eval`)")
    if not epath.is_file():
        raise RunDirError(f"{epath} not found: is {run_dir} a run directory from `votabench eval`?")
    return epath


def read_episodes(run_dir: Path, *, strict: bool = True) -> tuple[list[EpisodeRecord], list[Problem]]:
    """The episode records (deduplicated, last record of an id wins) and the problems of a run
    directory's ``episodes.jsonl``, under the policy in this module's docstring; the manifest is not
    read (:func:`read_run` reads both)."""
    run_dir = Path(run_dir)
    epath = _check_run_dir(run_dir)
    return _read_episodes(epath, strict)


def _read_episodes(epath: Path, strict: bool) -> tuple[list[EpisodeRecord], list[Problem]]:
    problems: list[Problem] = []
    try:
        data = epath.read_bytes()
    except OSError as e:
        raise RunDirError(f"{epath} cannot be read ({e})") from None
    by_id: dict[str, EpisodeRecord] = {}
    first_line: dict[str, int] = {}
    for lineno, line, torn in _lines(data):
        rec, kind, why = _parse(line)
        if rec is None:
            if torn:  # a hard kill mid-write: expected, never fatal
                problems.append(Problem("torn_tail", lineno, "unterminated last line skipped (killed run?)"))
                continue
            if strict:
                raise RunDirError(f"{epath}:{lineno}: {why}")
            problems.append(Problem(kind, lineno, why + "; skipped"))
            continue
        if rec.episode_id in by_id:
            problems.append(
                Problem(
                    "duplicate",
                    lineno,
                    f"{rec.episode_id} again (first on line {first_line[rec.episode_id]}); the last one wins",
                )
            )
        else:
            first_line[rec.episode_id] = lineno
        by_id[rec.episode_id] = rec
    return list(by_id.values()), problems


def read_run(run_dir: Path, *, strict: bool = True, require_manifest: bool = True) -> RunContents:
    """Manifest, episode records (deduplicated, last record of an id wins) and problems of a run
    directory, under the policy in this module's docstring."""
    run_dir = Path(run_dir)
    epath = _check_run_dir(run_dir)
    problems: list[Problem] = []
    manifest = read_manifest(run_dir)
    if manifest is None:
        if require_manifest:
            raise RunDirError(f"{run_dir / MANIFEST} not found: {run_dir} is not a complete run directory")
        problems.append(Problem("no_manifest", None, f"no {MANIFEST}"))
    records, found = _read_episodes(epath, strict)
    return RunContents(manifest, records, problems + found)
