"""The closed-loop runner: many episodes in flight, one batched policy call per runner step.

Guarantees a user can rely on:

* **Crash isolation.** An exception in the policy or the backend ends only that episode, recorded as a
  failure with the error; it stays in the SR denominator. A policy call that raises for a whole batch is
  retried lane by lane so that one bad input does not fail its neighbours.
* **Timeouts.** Policy calls run in a worker thread; a call past ``step_timeout`` fails the episodes of
  that call (a hang cannot be pinned on one lane) and the run goes on. ``episode_timeout`` bounds an
  episode's wall time. With ``step_timeout=None`` calls run inline, unguarded.
* **Durability.** Each finished episode is appended to ``episodes.jsonl`` and flushed (fsynced at least
  once a second and at the end). Ctrl-C (or SIGTERM) stops after the current step and leaves a consistent
  directory; ``resume=True`` skips recorded ids and repairs a torn last line left by a hard kill. One
  process writes a run directory at a time (``DIR/.lock``); worker processes die with their parent.
* **Infrastructure failures** (transport errors, a server's 5xx after retries, a dead worker) are
  recorded with ``error_kind="infra"``: not the model's result, so ``resume=True`` runs those episodes
  again, and ``max_infra_errors`` consecutive ones stop the run early with a message.
* **Determinism.** The same config and seed give the same records (in any lane count), given a
  deterministic policy.
"""

from __future__ import annotations

import contextlib
import inspect
import json
import math
import os
import queue
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime
from numbers import Integral
from pathlib import Path
from typing import Any

from votabench.data.models import Episode
from votabench.errors import VotabenchError, is_infra_error
from votabench.io import atomic_write_bytes, atomic_write_text
from votabench.policies.base import (
    AgentInput,
    EpisodeView,
    Policy,
    PolicyOutput,
    Privileged,
    coerce_output,
    is_privileged,
    views,
)
from votabench.records import (
    READABLE_SCHEMA_VERSIONS,
    SCHEMA_VERSION,
    EpisodeRecord,
    ErrorKind,
    RunManifest,
    data_provenance,
    encode_record,
    episodes_digest,
    git_commit,
    package_versions,
    scrub_secrets,
)
from votabench.rundir_lock import LOCK_NAME, check_unlocked, dir_lock
from votabench.session import EpisodeSession
from votabench.workers import die_with_parent

MANIFEST = "manifest.json"
EPISODES = "episodes.jsonl"
SUMMARY = "summary.json"
RETRIED = "retried.jsonl"  # infra-error records that a resume replaced, kept for the record


class RunError(VotabenchError):
    """A run cannot start or resume (bad options, a run directory of another run, ...)."""


@dataclass
class RunConfig:
    """Everything that decides a run's results (and is written to its manifest)."""

    policy: str
    policy_args: dict[str, Any] = field(default_factory=dict)
    split: str = "seen"
    types: list[str] | None = None
    limit: int | None = None
    episodes: list[str] | None = None
    lanes: int = 16
    workers: int = 0
    seed: int = 0
    backend: str = "symbolic"
    rules: str = "reference"
    observation: str = "text"
    step_timeout: float | None = 300.0
    episode_timeout: float | None = None
    # Stop the run after this many consecutive episodes ended on infrastructure errors (0: never).
    max_infra_errors: int = 20

    def __post_init__(self) -> None:
        if self.lanes < 1:
            raise RunError("lanes must be >= 1")
        if self.workers < 0:
            raise RunError("workers must be >= 0")
        if self.max_infra_errors < 0:
            raise RunError("max_infra_errors must be >= 0 (0 = never stop early)")
        bad = _non_finite(self.policy_args)
        if bad:  # NaN would fail every request (or silently sample garbage); refuse it before the run
            raise RunError(f"policy option {bad[0]}={bad[1]!r} is not a finite number")
        if self.limit is not None and self.limit < 0:
            raise RunError("limit must be >= 0")
        if self.observation not in ("text", "image", "both", "none"):
            raise RunError("observation must be one of text, image, both, none")
        if isinstance(self.seed, bool) or not isinstance(self.seed, Integral) or self.seed < 0:
            raise RunError(f"seed must be an integer >= 0 (as submissions require), not {self.seed!r}")
        for name in ("step_timeout", "episode_timeout"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and 0 < value < math.inf):
                raise RunError(f"{name} must be a number of seconds > 0 (or None: no limit), not {value!r}")
        if self.episodes is not None:  # an id given twice would run twice and the run never be complete
            self.episodes = list(dict.fromkeys(self.episodes))
        from votabench.world.rules import Rules

        try:
            Rules.resolve(self.rules)
        except ValueError as e:
            raise RunError(f"--rules {self.rules!r}: {e}") from None


def _non_finite(args: Any, prefix: str = "") -> tuple[str, float] | None:
    """The first option (``key`` or ``key.sub``) whose value is NaN or an infinity."""
    items = args.items() if isinstance(args, dict) else enumerate(args) if isinstance(args, list) else ()
    for k, v in items:
        name = f"{prefix}{k}"
        if isinstance(v, float) and not math.isfinite(v):
            return name, v
        found = _non_finite(v, name + ".") if isinstance(v, (dict, list)) else None
        if found:
            return found
    return None


# ------------------------------------------------------------------------------------------ building
def select_episodes(cfg: RunConfig) -> list[Episode]:
    """The run's episodes in benchmark order: split, then ``types`` / ``episodes`` filters, then ``limit``."""
    from votabench.data import load_episodes

    eps = load_episodes(cfg.split, types=cfg.types, ids=cfg.episodes)
    if cfg.types and not eps:
        from votabench.data import LABEL_ORDER

        raise RunError(
            f"no episodes of types {cfg.types} in {cfg.split!r}; types are: {', '.join(LABEL_ORDER)}"
        )
    return eps[: cfg.limit] if cfg.limit is not None else eps


def _accepts(factory: Callable[..., Any], name: str) -> bool:
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return True
    return any(p.name == name or p.kind is inspect.Parameter.VAR_KEYWORD for p in params)


def policy_factory(name: str, args: dict[str, Any] | None = None) -> Callable[..., Any]:
    """The factory of a policy (registry name or ``module:Class``), checked to take the options ``args``."""
    from votabench.registry import policies

    factory = policies.get(name)
    unknown = [k for k in args or {} if not _accepts(factory, k)]
    if unknown:
        try:
            accepted = [p for p in inspect.signature(factory).parameters if p != "self"]
        except (TypeError, ValueError):
            accepted = []
        raise RunError(
            f"policy {name!r} does not take option(s) {', '.join(unknown)}; "
            f"it takes: {', '.join(accepted) or 'none'}"
        )
    return factory


def make_policy(name: str, args: dict[str, Any] | None = None) -> Policy:
    """Build a policy by registry name or ``module:Class``, with a clear error for unknown options."""
    factory = policy_factory(name, args)
    try:
        policy = factory(**(args or {}))
    except (TypeError, ValueError) as e:
        raise RunError(f"cannot create policy {name!r}: {e}") from e
    except VotabenchError:
        raise
    except Exception as e:  # a policy that cannot start (a bad URL, a missing file) is a setup problem too
        raise RunError(f"cannot create policy {name!r}: {_one_line(e)}") from e
    if not callable(getattr(policy, "act", None)):
        raise RunError(f"{name!r} built a {type(policy).__name__}, which has no act(inputs) method")
    return policy  # type: ignore[return-value]


def policy_accepts(name: str, option: str) -> bool:
    from votabench.registry import policies

    return _accepts(policies.get(name), option)


def make_backend(cfg: RunConfig) -> Any:
    from votabench.registry import backends

    try:
        return backends.create(cfg.backend, rules=cfg.rules, observation=cfg.observation)
    except VotabenchError:
        raise
    except Exception as e:  # a backend that cannot start is a setup problem, not an episode's failure
        raise RunError(f"cannot start backend {cfg.backend!r}: {_one_line(e)}") from e


# ---------------------------------------------------------------------------------------- run folder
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
        try:
            return RunManifest.model_validate_json(self.manifest_path.read_text())
        except FileNotFoundError:
            return None
        except ValueError as e:
            raise RunError(f"{self.manifest_path} is not a valid run manifest: {e}") from None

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
        keep, moved = [], []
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

    def write_summary(self, summary: dict[str, Any]) -> None:
        text = json.dumps(summary, indent=2) + "\n"
        with contextlib.suppress(OSError):
            if self.summary_path.read_text(encoding="utf-8") == text:
                return  # unchanged (a finished run resumed): nothing to write, even in a read-only folder
        atomic_write_text(self.summary_path, text)


def _check_new_run_dir(rd: RunDir) -> None:
    """Refuse to start a new run in a file, below a file, or in a folder of other files."""
    path = rd.path
    existing = next((p for p in (path, *path.parents) if p.exists()), Path("."))
    if existing.exists() and not existing.is_dir():
        what = "is a file" if existing == path else f"is below {existing}, which is a file"
        raise RunError(f"{path} {what}, not a run directory; choose another --out")
    if existing == path and rd.read_manifest() is None:
        others = sorted(p.name for p in path.iterdir() if not p.name.startswith("."))
        if others:
            raise RunError(
                f"{path} is not empty ({len(others)} entries, e.g. {others[0]!r}) and holds no "
                "votabench run; choose a new or empty --out"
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


# ------------------------------------------------------------------------------------- policy calls
class PolicyTimeout(Exception):
    pass


class _Caller:
    """Runs policy calls in a daemon worker thread so that a hanging call can be abandoned."""

    def __init__(self) -> None:
        self._jobs: queue.Queue[Any] | None = None
        self._thread: threading.Thread | None = None

    def _start(self) -> None:
        jobs: queue.Queue[Any] = queue.Queue()

        def work() -> None:
            while True:
                job = jobs.get()
                if job is None:
                    return
                fn, box, done = job
                try:
                    box["value"] = fn()
                except BaseException as e:
                    box["error"] = e
                done.set()

        self._jobs = jobs
        self._thread = threading.Thread(target=work, name="votabench-policy", daemon=True)
        self._thread.start()

    def call(self, fn: Callable[[], Any], timeout: float | None, should_stop: Callable[[], bool]) -> Any:
        if timeout is None:  # no watchdog asked for: call inline (no thread hand-off per runner step)
            return fn()
        if self._jobs is None:
            self._start()
        assert self._jobs is not None
        box: dict[str, Any] = {}
        done = threading.Event()
        self._jobs.put((fn, box, done))
        deadline = None if timeout is None else time.monotonic() + timeout
        # Wait in slices so that Ctrl-C is noticed while a slow policy call is in progress.
        while not done.wait(0.05 if deadline is None else max(0.0, min(0.05, deadline - time.monotonic()))):
            if should_stop():
                self._abandon()
                raise KeyboardInterrupt
            if deadline is not None and time.monotonic() >= deadline:
                self._abandon()
                raise PolicyTimeout(f"policy call did not return within {timeout:g} s")
        if "error" in box:
            raise box["error"]
        return box.get("value")

    def _abandon(self) -> None:
        # The stuck thread is a daemon and keeps running; later calls get a fresh one.
        self._jobs, self._thread = None, None

    def close(self) -> None:
        if self._jobs is not None:
            self._jobs.put(None)
        self._jobs, self._thread = None, None


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}".strip().splitlines()[0][:500] if str(e) else type(e).__name__


def _where(e: BaseException) -> str:
    tb = traceback.extract_tb(e.__traceback__)
    return f"{Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else "?"


def coerce_outputs(result: Any, n: int) -> list[PolicyOutput]:
    """The policy's answer as ``n`` PolicyOutputs. A wrong container or count is a policy bug (raises
    ValueError); a bad element becomes an invalid output of that lane."""
    if isinstance(result, (str, bytes)) or not isinstance(result, Sequence):
        raise ValueError(f"policy.act returned {type(result).__name__}, not a list of outputs")
    if len(result) != n:
        raise ValueError(f"policy.act returned {len(result)} outputs for {n} inputs")
    return [coerce_output(r) for r in result]


# -------------------------------------------------------------------------------------------- lanes
@dataclass
class _Lane:
    lane: int
    session: EpisodeSession
    started: float
    policy_s: float = 0.0


@dataclass
class RunResult:
    out_dir: Path
    summary: dict[str, Any]
    n_selected: int
    n_new: int
    n_skipped: int
    interrupted: bool
    elapsed_s: float
    stop_reason: str | None = None  # why the run stopped early on its own (consecutive infra errors)
    n_retried: int = 0  # infra-error records of an earlier attempt that this resume ran again


class Runner:
    """Runs a RunConfig into a run directory (or in memory with ``out_dir=None``)."""

    def __init__(
        self,
        cfg: RunConfig,
        out_dir: Path | None = None,
        *,
        resume: bool = False,
        progress: bool = True,
        policy: Policy | None = None,
        on_record: Callable[[EpisodeRecord], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.run_dir = RunDir(out_dir) if out_dir is not None else None
        self.resume = resume
        self.progress = progress
        self._policy = policy
        self.on_record = on_record
        self.records: list[EpisodeRecord] = []
        self._resumed: list[EpisodeRecord] = []
        self._stop = False
        self._new_manifest: RunManifest | None = None  # a new run's manifest, written once the run starts
        self._created: list[Path] = []  # folders this run created (removed again if it fails at once)
        self._wrote_manifest = False
        self.stop_reason: str | None = None
        self._infra_streak = 0
        self._n_retried = 0

    # ------------------------------------------------------------------------------------- public
    def run(self) -> RunResult:
        t0 = time.perf_counter()
        # Ctrl-C and SIGTERM are handled from here to the summary: whenever they arrive, the run stops
        # with a consistent directory and a summary marked interrupted.
        with self._sigint_guard():
            episodes = select_episodes(self.cfg)
            if self.run_dir is not None:
                check_unlocked(self.run_dir.path)  # a second writer is told so before anything else
            done_ids = self._prepare_dir(episodes)  # a first look, writing nothing
            todo = [e for e in episodes if e.id not in done_ids]
            policy, owned = self._policy, False
            if todo:
                from votabench.registry import backends

                backends.get(self.cfg.backend)  # an unknown name fails before the run folder exists
            if todo and policy is None:  # so does a policy that cannot start
                if self.cfg.workers > 1:
                    policy_factory(self.cfg.policy, self.cfg.policy_args)
                else:
                    policy, owned = make_policy(self.cfg.policy, self.cfg.policy_args), True
            self._created = _missing_folders(self.run_dir.path) if self.run_dir else []
            interrupted = False
            try:
                # Nothing to run (a finished run resumed) writes nothing, so it needs no lock (and a
                # read-only folder still reports); check_unlocked above refused a live writer.
                writes = self.run_dir is not None and (bool(todo) or self._new_manifest is not None)
                locked = dir_lock(self.run_dir.path, "eval") if writes else contextlib.nullcontext()
                with locked:  # one writer per run directory, from here to the summary
                    if writes:  # again under the lock: another writer may have run meanwhile
                        done_ids = self._prepare_dir(episodes)
                        todo = [e for e in episodes if e.id not in done_ids]
                    self._open_dir()
                    try:
                        if todo and not self._stop:
                            if self.cfg.workers > 1:
                                self._run_processes(todo, len(episodes), len(done_ids))
                            else:
                                assert policy is not None
                                self._run_local(todo, len(episodes), len(done_ids), policy)
                    except KeyboardInterrupt:
                        interrupted = True
                    finally:
                        if self.run_dir is not None:
                            self.run_dir.close()
                    interrupted = interrupted or (self._stop and self.stop_reason is None)
                    summary = self._summarize(len(episodes), interrupted)
            except BaseException:
                self._discard_failed_start()
                raise
            finally:
                close = getattr(policy, "close", None)
                if owned and callable(close):
                    close()  # the runner built it, the runner closes it (HTTP clients, model memory)
        return RunResult(
            out_dir=self.run_dir.path if self.run_dir else Path("."),
            summary=summary,
            n_selected=len(episodes),
            n_new=len(self.records),
            n_skipped=len(done_ids),
            interrupted=interrupted,
            elapsed_s=time.perf_counter() - t0,
            stop_reason=self.stop_reason,
            n_retried=self._n_retried,
        )

    def stop(self) -> None:
        """Ask the run to stop after the current runner step (what Ctrl-C does)."""
        self._stop = True

    # ---------------------------------------------------------------------------------- run folder
    def _manifest(self, episodes: list[Episode]) -> RunManifest:
        cfg = self.cfg
        config = {
            k: v for k, v in asdict(cfg).items() if k not in ("policy", "policy_args", "backend", "rules")
        }
        return RunManifest(
            policy=cfg.policy,
            policy_args=scrub_secrets(cfg.policy_args),
            backend=cfg.backend,
            rules=cfg.rules,
            observation=cfg.observation,
            seed=cfg.seed,
            split=cfg.split,
            config=config,
            episode_ids=[e.id for e in episodes],
            episodes_sha256=episodes_digest(episodes),
            data=data_provenance(),
            packages=package_versions(),
            git_commit=git_commit(),
        )

    def _prepare_dir(self, episodes: list[Episode]) -> set[str]:
        if self.run_dir is None:
            return set()
        rd = self.run_dir
        new = self._manifest(episodes)
        has_records = rd.episodes_path.exists() and rd.episodes_path.stat().st_size > 0
        if not has_records:  # a new run, or one that stopped before its first episode: nothing to keep
            _check_new_run_dir(rd)
            self._new_manifest = new
            return set()
        old = rd.read_manifest()
        if not self.resume:
            raise RunError(
                f"{rd.path} already holds a run; pass --resume to continue it, or choose another --out"
            )
        if old is None:
            raise RunError(
                f"{rd.path} has episode records but no {MANIFEST}; cannot check it is the same run"
            )
        if old.schema_version not in READABLE_SCHEMA_VERSIONS:
            raise RunError(
                f"{rd.path} was written with run schema {old.schema_version}; this votabench resumes "
                f"schema {', '.join(map(str, READABLE_SCHEMA_VERSIONS))}"
            )
        keys = ("policy", "policy_args", "backend", "rules", "observation", "seed", "split", "episode_ids")
        diff = [k for k in keys if getattr(old, k) != getattr(new, k)]
        for k in ("step_timeout", "episode_timeout"):  # timeouts decide results too (older runs: unchecked)
            if k in old.config and old.config[k] != new.config.get(k):
                diff.append(f"{k} (recorded {old.config[k]}, now {new.config.get(k)})")
        if old.episodes_sha256 != new.episodes_sha256 and "episode_ids" not in diff:
            diff.append("episode data")
        if diff:
            raise RunError(f"cannot resume {rd.path}: {', '.join(diff)} differ from the recorded run")
        recorded = read_records(rd.episodes_path, repair=True)
        if any(r.get("error_kind") == "infra" for r in recorded):
            self._n_retried = rd.set_aside_retryable()  # their episodes run again
            recorded = [r for r in recorded if r.get("error_kind") != "infra"]
        if old.schema_version != SCHEMA_VERSION:
            rd.write_manifest(old.model_copy(update={"schema_version": SCHEMA_VERSION}))
        wanted = set(new.episode_ids)
        try:
            self._resumed = [EpisodeRecord.model_validate(r) for r in recorded if r["episode_id"] in wanted]
        except ValueError as e:
            raise RunError(
                f"{rd.episodes_path} holds a record that is not a valid EpisodeRecord: {e}"
            ) from None
        return {r.episode_id for r in self._resumed}

    def _summarize(self, n_selected: int, interrupted: bool) -> dict[str, Any]:
        from votabench.metrics import summarize

        records: list[Any] = [*self._resumed, *self.records]
        summary = summarize(records)
        latest: dict[str, EpisodeRecord] = {r.episode_id: r for r in records}
        n_infra = sum(r.retryable for r in latest.values())
        summary["n_selected"] = n_selected
        summary["n_recorded"] = summary["n_episodes"]
        summary["n_infra_errors"] = n_infra  # retried by --resume: the run is not complete while any remain
        summary["complete"] = summary["n_episodes"] == n_selected and n_infra == 0
        summary["interrupted"] = interrupted
        if self.stop_reason is not None:
            summary["stop_reason"] = self.stop_reason
        if self.run_dir is not None:
            self.run_dir.write_summary(summary)
        return summary

    def _open_dir(self) -> None:
        """Write a new run's manifest (the folders it needs were noted in ``_created`` beforehand)."""
        if self.run_dir is None or self._new_manifest is None:
            return
        self._wrote_manifest = not self.run_dir.manifest_path.exists()
        self.run_dir.write_manifest(self._new_manifest)

    def _discard_failed_start(self) -> None:
        """A new run that stopped with an error before its first record leaves no folder behind."""
        rd = self.run_dir
        if rd is None or self._new_manifest is None or self.records:
            return
        with contextlib.suppress(OSError):
            if rd.episodes_path.exists() and rd.episodes_path.stat().st_size == 0:
                rd.episodes_path.unlink()
            if self._wrote_manifest:
                rd.manifest_path.unlink(missing_ok=True)
            if self._created:  # a folder this run made: its lock file goes too (no other run knew it)
                (rd.path / LOCK_NAME).unlink(missing_ok=True)
            for d in self._created:  # innermost first; stops at a folder that is not empty
                d.rmdir()

    def _emit(self, rec: EpisodeRecord, *, streak: bool = True) -> None:
        if self.run_dir is not None:
            rec = self.run_dir.append(rec)  # what was written: a stub if the record could not be encoded
        self.records.append(rec)
        if streak:
            self._count_infra(rec)
        if self.on_record is not None:
            self.on_record(rec)

    def _count_infra(self, rec: EpisodeRecord) -> None:
        """Stop early when the last ``max_infra_errors`` episodes all failed on the infrastructure: a dead
        server would otherwise fail every remaining episode in turn."""
        if not rec.retryable:
            self._infra_streak = 0
            return
        self._infra_streak += 1
        n = self.cfg.max_infra_errors
        if n and self._infra_streak >= n and self.stop_reason is None:
            self.stop_reason = f"the last {n} episodes all failed on infrastructure errors ({rec.error})"
            self._stop = True

    @contextlib.contextmanager
    def _sigint_guard(self) -> Iterator[None]:
        """Ctrl-C and SIGTERM stop after the current step; a second one stops at once."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum: int, frame: Any) -> None:
            if self._stop:  # a second Ctrl-C: stop now
                raise KeyboardInterrupt
            self._stop = True

        previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for sig, old in previous.items():
                signal.signal(sig, old)

    # ------------------------------------------------------------------------------------- the loop
    def _run_processes(self, todo: list[Episode], n_total: int, n_done: int) -> None:
        """``cfg.workers`` processes, each with its own policy, backends and lanes; records come back here
        so that only this process writes the run directory."""
        import multiprocessing as mp

        if self._policy is not None:
            raise RunError("a policy object cannot be shared with worker processes; pass its name instead")
        policy_factory(self.cfg.policy, self.cfg.policy_args)  # a bad name or option fails here, not N times
        ctx = mp.get_context("spawn")
        results: Any = ctx.Queue()
        stop = ctx.Event()
        n = min(self.cfg.workers, len(todo))
        shares = [[e.id for e in todo[i::n]] for i in range(n)]
        me = os.getpid()
        procs = [
            ctx.Process(target=_worker_main, args=(asdict(self.cfg), ids, i, results, stop, me), daemon=True)
            for i, ids in enumerate(shares)
        ]
        for p in procs:
            p.start()
        pending = {i: set(ids) for i, ids in enumerate(shares)}
        running = set(range(n))
        by_id = {e.id: e for e in todo}
        try:
            with _progress(self.progress, n_total, n_done) as bar:
                while running:
                    if self._stop:
                        stop.set()
                    try:
                        worker, payload = results.get(timeout=0.2)
                    except queue.Empty:
                        for i in list(running):
                            if not procs[i].is_alive() and results.empty():
                                running.discard(i)
                                if not stop.is_set():
                                    self._worker_died(i, procs[i].exitcode, pending[i], by_id, bar)
                        continue
                    if payload is None:
                        running.discard(worker)
                    elif isinstance(payload, str) and payload.startswith("!"):
                        stop.set()
                        raise RunError(f"worker {worker} failed: {payload[1:]}")
                    else:
                        rec = EpisodeRecord.model_validate_json(payload)
                        pending[worker].discard(rec.episode_id)
                        self._emit(rec)
                        bar(rec)
        finally:
            stop.set()
            for p in procs:
                p.join(timeout=5)
                if p.is_alive():
                    p.terminate()

    def _worker_died(
        self, i: int, code: int | None, left: set[str], by_id: dict[str, Episode], bar: Callable[..., None]
    ) -> None:
        # A crashed worker (segfault, OOM kill) must not drop its episodes from the denominator, nor pass
        # them off as the model's failures: they are infra errors, run again by --resume. They do not count
        # toward the early stop (they come all at once, not from recent requests).
        for eid in sorted(left):
            s = EpisodeSession(None, by_id[eid], seed=self.cfg.seed, rules=self.cfg.rules)  # type: ignore[arg-type]
            s.fail(
                "error", f"worker process {i} exited with code {code} before finishing this episode", "infra"
            )
            rec = s.record()
            self._emit(rec, streak=False)
            bar(rec)
        left.clear()

    def _run_local(self, todo: list[Episode], n_total: int, n_done: int, policy: Policy) -> None:
        with _progress(self.progress, n_total, n_done) as bar:

            def emit(rec: EpisodeRecord) -> None:
                self._emit(rec)
                bar(rec)

            run_lanes(self.cfg, policy, todo, emit, should_stop=lambda: self._stop)


def _worker_main(
    cfg_dict: dict[str, Any], ids: list[str], worker: int, results: Any, stop: Any, parent_pid: int
) -> None:
    """A worker process: its own policy and backends; finished records go back to the parent."""
    die_with_parent(parent_pid)  # a killed parent must not leave this process (and a GPU's memory) behind
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    try:
        from votabench.data import load_episodes

        cfg = RunConfig(**cfg_dict)
        episodes = load_episodes(cfg.split, ids=ids)
        policy = make_policy(cfg.policy, cfg.policy_args)

        def send(rec: EpisodeRecord) -> None:
            results.put((worker, encode_record(rec)[0]))

        run_lanes(cfg, policy, episodes, send, stop.is_set)
        close = getattr(policy, "close", None)
        if callable(close):
            close()
    except BaseException as e:
        results.put((worker, f"!{_one_line(e)}"))
    finally:
        results.put((worker, None))


def run_lanes(
    cfg: RunConfig,
    policy: Policy,
    episodes: Sequence[Episode],
    emit: Callable[[EpisodeRecord], None],
    should_stop: Callable[[], bool] = lambda: False,
) -> None:
    """The lane loop: keep up to ``cfg.lanes`` episodes in flight, one ``policy.act`` per runner step."""
    pending = list(reversed(episodes))
    backends: list[Any] = []
    lanes: list[_Lane | None] = [None] * min(cfg.lanes, len(episodes))
    caller = _Caller()
    stats: dict[str, int] = {}
    try:
        while not should_stop():
            started = _fill_lanes(cfg, lanes, pending, backends, emit, stats)
            active = [ln for ln in lanes if ln is not None]
            if not active:
                break
            if started:
                _policy_reset(policy, started, caller, cfg, lanes, emit, should_stop)
                active = [ln for ln in lanes if ln is not None]
                if not active:
                    continue
            outputs, call_s = _policy_act(policy, active, caller, cfg, should_stop)
            for ln, out in zip(active, outputs, strict=True):
                ln.policy_s += call_s
                if isinstance(out, BaseException):
                    reason = "timeout" if isinstance(out, PolicyTimeout) else "error"
                    ln.session.fail(reason, f"policy: {_one_line(out)}", _kind(out, "policy"))
                elif out.error and out.infra:  # the server or the network failed, not the model
                    ln.session.fail("error", f"policy: {out.error}", "infra")
                else:
                    try:
                        ln.session.step(out, policy_s=round(call_s, 6))
                    except Exception as e:
                        why = f"backend: {_one_line(e)} ({_where(e)})"
                        ln.session.fail("error", why, _kind(e, "backend"))
                if (
                    not ln.session.finished
                    and cfg.episode_timeout is not None
                    and time.monotonic() - ln.started > cfg.episode_timeout
                ):
                    ln.session.fail("timeout", f"episode ran past its {cfg.episode_timeout:g} s limit")
                if ln.session.finished:
                    _finish(ln, emit)
                    lanes[ln.lane] = None
    finally:
        caller.close()


def _kind(e: BaseException, default: ErrorKind) -> ErrorKind:
    return "infra" if is_infra_error(e) else default


def _finish(ln: _Lane, emit: Callable[[EpisodeRecord], None]) -> None:
    total = time.monotonic() - ln.started
    emit(ln.session.record({"policy_s": round(ln.policy_s, 6), "total_s": round(total, 6)}))


def _fill_lanes(
    cfg: RunConfig,
    lanes: list[_Lane | None],
    pending: list[Episode],
    backends: list[Any],
    emit: Callable[[EpisodeRecord], None],
    stats: dict[str, int],
) -> list[_Lane]:
    started = []
    for i in range(len(lanes)):
        while lanes[i] is None and pending:
            ep = pending.pop()
            while len(backends) <= i:
                backends.append(None)
            if backends[i] is None:
                backends[i] = make_backend(cfg)  # raises: a run whose backend cannot start stops here
            ln = _Lane(i, EpisodeSession(backends[i], ep, seed=cfg.seed, rules=cfg.rules), time.monotonic())
            try:
                ln.session.reset()
            except Exception as e:
                if isinstance(e, VotabenchError) and not stats.get("resets"):
                    # The very first reset of the run fails on purpose (missing data, unavailable simulator):
                    # a setup problem that would fail every episode alike, so stop with its message.
                    raise RunError(f"backend {cfg.backend!r} cannot start episodes: {e}") from e
                ln.session.fail("error", f"backend reset: {_one_line(e)} ({_where(e)})", _kind(e, "backend"))
                backends[i] = None  # a backend that failed to reset may be broken: rebuild it
                _finish(ln, emit)
                continue
            stats["resets"] = stats.get("resets", 0) + 1
            lanes[i] = ln
            started.append(ln)
    return started


def _inputs(active: Sequence[_Lane], privileged: bool) -> list[AgentInput]:
    """The lanes' inputs; the episode and the true state reach only a privileged policy."""
    return [
        AgentInput(
            lane=ln.lane,
            episode=EpisodeView.of(ln.session.episode),
            observation=ln.session.observation,  # type: ignore[arg-type]
            history=list(ln.session.history),
            privileged=Privileged(ln.session.episode, getattr(ln.session.backend, "state", None))
            if privileged
            else None,
        )
        for ln in active
    ]


def _policy_reset(
    policy: Policy,
    started: list[_Lane],
    caller: _Caller,
    cfg: RunConfig,
    lanes: list[_Lane | None],
    emit: Callable[[EpisodeRecord], None],
    should_stop: Callable[[], bool],
) -> None:
    reset = getattr(policy, "reset", None)
    if not callable(reset):
        return
    eps = views([ln.session.episode for ln in started])
    try:
        caller.call(lambda: reset(eps), cfg.step_timeout, should_stop)
    except KeyboardInterrupt:
        raise
    except BaseException as e:
        reason = "timeout" if isinstance(e, PolicyTimeout) else "error"
        for ln in started:
            ln.session.fail(reason, f"policy.reset: {_one_line(e)}", _kind(e, "policy"))
            _finish(ln, emit)
            lanes[ln.lane] = None


def _policy_act(
    policy: Policy, active: list[_Lane], caller: _Caller, cfg: RunConfig, should_stop: Callable[[], bool]
) -> tuple[list[PolicyOutput | BaseException], float]:
    """One batched call; on an exception, the batch is retried lane by lane to isolate the culprit."""
    inputs = _inputs(active, is_privileged(policy))
    t0 = time.perf_counter()
    try:
        result = caller.call(lambda: policy.act(inputs), cfg.step_timeout, should_stop)
        outs: list[PolicyOutput | BaseException] = list(coerce_outputs(result, len(inputs)))
        return outs, time.perf_counter() - t0
    except KeyboardInterrupt:
        raise
    except PolicyTimeout as e:
        return [e] * len(inputs), time.perf_counter() - t0
    except Exception as e:
        if len(inputs) == 1:
            return [e], time.perf_counter() - t0
    outs = []
    for inp in inputs:
        try:
            r = caller.call(lambda inp=inp: policy.act([inp]), cfg.step_timeout, should_stop)
            outs.append(coerce_outputs(r, 1)[0])
        except KeyboardInterrupt:
            raise
        except Exception as e:
            outs.append(e)
    return outs, time.perf_counter() - t0


@contextlib.contextmanager
def _progress(enabled: bool, total: int, done: int) -> Iterator[Callable[[EpisodeRecord], None]]:
    """A rich progress bar with the running success rate; a no-op callback when disabled."""
    if not enabled:
        yield lambda rec: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    counts = {"n": 0, "ok": 0, "crashed": 0}
    with Progress(
        TextColumn("[bold]eval"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("SR {task.fields[sr]}  crashed {task.fields[crashed]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),  # stdout keeps only the results table
        transient=False,
    ) as prog:
        task = prog.add_task("eval", total=total, completed=done, sr="–", crashed=0)

        def update(rec: EpisodeRecord) -> None:
            counts["n"] += 1
            counts["ok"] += rec.success
            counts["crashed"] += rec.error is not None
            prog.update(
                task, advance=1, sr=f"{100 * counts['ok'] / counts['n']:.1f}%", crashed=counts["crashed"]
            )

        yield update


def run(cfg: RunConfig, out_dir: Path | None = None, **kwargs: Any) -> RunResult:
    """Run ``cfg`` (see :class:`Runner`)."""
    return Runner(cfg, out_dir, **kwargs).run()
