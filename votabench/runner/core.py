"""The driver: selects episodes, owns the run directory (the one writer), hands episodes to an executor.

Whatever the executor (local lanes, worker processes, Ray actors), records come back here and are
written here, so manifest, records, resume and summary are the same.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from votabench.data.models import Episode
from votabench.errors import VotabenchError
from votabench.loop.workers import soft_interrupts
from votabench.policies.base import Policy, is_privileged
from votabench.policies.provenance import KEY as PROVENANCE
from votabench.policies.provenance import policy_provenance
from votabench.policies.recorded import resolved_config, run_settings
from votabench.runner.config import RunConfig, RunError, make_policy, policy_factory, select_episodes
from votabench.runner.executors import Executor, Job, LocalExecutor, ProcessExecutor
from votabench.runner.progress import _progress
from votabench.runner.writer import MANIFEST, RunDir, _check_new_run_dir, _missing_folders, read_resumable
from votabench.runs.records import (
    EpisodeRecord,
    RunManifest,
    RunSummary,
    check_resume,
    data_provenance,
    differences,
    episodes_digest,
    git_commit,
    package_versions,
    scrub_secrets,
)
from votabench.runs.rundir_lock import LOCK_NAME, check_unlocked, dir_lock
from votabench.wording import opt


def make_executor(cfg: RunConfig, policy: Policy | None) -> Executor:
    """The executor ``cfg`` asks for (``policy``: the driver's own, for the local loop)."""
    if cfg.executor == "ray":
        from votabench.runner.ray_executor import RayExecutor

        return RayExecutor()
    if cfg.workers > 1:
        return ProcessExecutor()
    assert policy is not None
    return LocalExecutor(policy)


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
        from votabench.policies.cache import active_dir

        # The cache of model calls (--cache, else $VOTABENCH_CACHE) named in the config as an absolute
        # path, so worker processes and Ray actors, whatever their working directory, use the same one.
        where = Path(cfg.cache).expanduser() if cfg.cache is not None else active_dir()
        self.cfg = cfg if where is None else replace(cfg, cache=os.path.abspath(where))
        self.run_dir = RunDir(out_dir) if out_dir is not None else None
        self.resume = resume
        self.progress = progress
        self._policy = policy
        self._built: Policy | None = policy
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
        self._old_manifest: RunManifest | None = None  # the recorded run a resume continues
        self._resolved: dict[str, Any] | None = None  # what the policy resolved (resolved_config)
        self._resolved_read = False
        self._digest: tuple[tuple[str, ...], str] | None = None  # (episode ids, their digest)
        self.executor_stats: dict[str, Any] = {}  # per-worker throughput of this attempt (manifest)
        # Workers (processes, Ray actors) build their own policy from its name and options.
        self._remote = cfg.executor == "ray" or cfg.workers > 1
        if self._remote and policy is not None:
            raise RunError("a policy object cannot be shared with worker processes; pass its name instead")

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
                if self.cfg.executor == "ray":  # so does a Ray cluster that does not answer (in seconds)
                    from votabench.runner.ray_executor import check_ray_address

                    check_ray_address(self.cfg.ray_address)
            if todo and policy is None:  # what the policy talks to: recorded, and a resume must match it
                self._resolve()
            if todo and policy is None:  # so does a policy that cannot start
                if self._remote:  # built by each worker; a bad name or option fails here, not N times
                    policy_factory(self.cfg.policy, self.cfg.policy_args)
                else:
                    policy, owned = (
                        make_policy(self.cfg.policy, self.cfg.policy_args, cache=self.cfg.cache),
                        True,
                    )
            self._built = policy  # what the lanes decide privilege by (the manifest records it)
            self._created = _missing_folders(self.run_dir.path) if self.run_dir else []
            interrupted = False
            try:
                # Nothing to run (a finished run resumed) writes nothing, so it needs no lock (and a
                # read-only folder still reports); check_unlocked above refused a live writer.
                writes = self.run_dir is not None and (bool(todo) or self._new_manifest is not None)
                locked = (
                    dir_lock(self.run_dir.path, "eval")
                    if writes and self.run_dir is not None
                    else contextlib.nullcontext()
                )
                with locked:  # one writer per run directory, from here to the summary
                    if writes:  # again under the lock: another writer may have run meanwhile
                        done_ids = self._prepare_dir(episodes)
                        todo = [e for e in episodes if e.id not in done_ids]
                    self._open_dir()
                    try:
                        if todo and not self._stop:
                            self._execute(todo, len(episodes), len(done_ids), policy)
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
        policy_args, recipe = run_settings(self.cfg.policy, self.cfg.policy_args, self.cfg.observation)
        manifest = RunManifest(
            config=replace(self.cfg, policy_args=scrub_secrets(policy_args)),
            recipe=recipe,
            episode_ids=[e.id for e in episodes],
            episodes_sha256=self._episodes_digest(episodes),
            data=data_provenance(),
            resolved=self._resolved,
            policy_privileged=self._privileged(),
            packages=package_versions(),
            git_commit=git_commit(),
        )
        found = policy_provenance(self.cfg.policy, policy_args)  # model file, chat template hashes
        return manifest.model_copy(update={PROVENANCE: found}) if found else manifest

    def _episodes_digest(self, episodes: list[Episode]) -> str:
        """The selection's digest, once per run: the run folder is prepared twice (a first look, then
        under the lock), and hashing every episode's content is a tenth of an expert eval."""
        key = tuple(e.id for e in episodes)
        if self._digest is None or self._digest[0] != key:
            self._digest = (key, episodes_digest(episodes))
        return self._digest[1]

    def _resolve(self) -> None:
        """Ask the policy what it resolves beyond its options (:func:`resolved_config`), once: a new run
        records it, a resume refuses a run whose recorded one differs."""
        if not self._resolved_read:
            try:
                self._resolved = resolved_config(self.cfg.policy, self.cfg.policy_args)
            except VotabenchError:
                raise
            except Exception as e:  # a hook that cannot work is a policy that cannot start
                why = f"{type(e).__name__}: {e}".strip().splitlines()[0][:500]
                raise RunError(f"cannot start policy {self.cfg.policy!r}: {why}") from e
            self._resolved_read = True
        if self._new_manifest is not None:
            self._new_manifest = self._new_manifest.model_copy(update={"resolved": self._resolved})
        if self._old_manifest is not None:
            self._check_resolved(self._old_manifest)

    def _check_resolved(self, old: RunManifest) -> None:
        if old.resolved is None or self._resolved is None or not self._resolved_read:
            return  # a run recorded before resolved configurations, or a policy that resolves nothing
        diff = differences({"resolved": old.resolved}, {"resolved": self._resolved})
        if diff:
            verb = "differs" if len(diff) == 1 else "differ"
            where = self.run_dir.path if self.run_dir is not None else "the run"
            raise RunError(
                f"cannot resume {where}: {', '.join(diff)} {verb} from the recorded run (the server, its "
                "model or the base URL changed); resume against the recorded ones, or choose another --out"
            )

    def _privileged(self) -> bool:
        """Whether the run's policy gets privileged inputs: the lanes ask the policy object; before it is
        built, or where workers build their own, its factory (the class attribute) tells."""
        if self._built is not None:
            return is_privileged(self._built)
        from votabench.registry import policies

        return is_privileged(policies.get(self.cfg.policy))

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
                f"{rd.path} already holds a run; pass {opt('--resume', 'resume=True')} to continue it, or "
                f"choose another {opt('--out', 'run directory')}"
            )
        if old is None:
            raise RunError(
                f"{rd.path} has episode records but no {MANIFEST}; cannot check it is the same run"
            )
        # The recipe holds the template's content hash: a template file edited in place is another run.
        also = (*RunManifest.COMPARED, *(("recipe",) if old.recipe is not None else ()))
        check_resume(
            old, new, rd.path, error=RunError, also=also,
            hint=f"resume with the recorded options, or choose another {opt('--out', 'run directory')}",
        )  # fmt: skip
        self._old_manifest = old
        self._check_resolved(old)
        was, now = (_hashes((m.model_extra or {}).get(PROVENANCE)) for m in (old, new))
        if was and now and was != now:  # older runs recorded none: nothing to compare
            raise RunError(
                f"cannot resume {rd.path}: the model (its weights' file or chat template) differs from the "
                "recorded run; resume with the recorded model, or choose another --out"
            )
        recorded = read_resumable(rd)
        if any(r.error_kind == "infra" for r in recorded):
            self._n_retried = rd.set_aside_retryable()  # their episodes run again
            recorded = [r for r in recorded if r.error_kind != "infra"]
        if old.migrated:  # an older layout: rewritten in this one
            rd.write_manifest(old)
        wanted = set(new.episode_ids)
        self._resumed = [r for r in recorded if r.episode_id in wanted]
        return {r.episode_id for r in self._resumed}

    def _summarize(self, n_selected: int, interrupted: bool) -> dict[str, Any]:
        from votabench.scoring.metrics import summarize
        from votabench.scoring.usage import accounting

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
        summary |= accounting(list(latest.values()))  # tokens, latency, the cache's hits and misses
        if self.run_dir is not None:
            self.run_dir.write_summary(RunSummary.model_validate(summary))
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

        def stop() -> None:
            self._stop = True

        # The policy call in progress finishes first (a model's generate, an HTTP request): say so.
        note = "stopping after the current step (again: stop at once)"
        with soft_interrupts(stop, lambda: self._stop, message=note):
            yield

    # ------------------------------------------------------------------------------------- the loop

    # ------------------------------------------------------------------------------------- the loop
    def _execute(self, todo: list[Episode], n_total: int, n_done: int, policy: Policy | None) -> None:
        """Hand ``todo`` to the configured executor; its records come back to :meth:`_emit`."""
        executor = make_executor(self.cfg, policy)
        with _progress(self.progress, n_total, n_done) as bar:

            def emit(rec: EpisodeRecord) -> None:
                self._emit(rec)
                bar(rec)

            def emit_lost(rec: EpisodeRecord) -> None:
                self._emit(rec, streak=False)
                bar(rec)

            job = Job(self.cfg, todo, emit, emit_lost, should_stop=lambda: self._stop)
            try:
                executor.run(job)
            finally:
                self.executor_stats = job.stats
                self._record_throughput()
                self._record_cache()

    def _record_throughput(self) -> None:
        """Per-worker throughput of this attempt, in the manifest (``executor``; not compared on resume)."""
        rd = self.run_dir
        if rd is None or not self.executor_stats:
            return
        manifest = rd.read_manifest()
        if manifest is not None:
            rd.write_manifest(manifest.model_copy(update={"executor": self.executor_stats}))

    def _record_cache(self) -> None:
        """The cache of model calls this attempt used, and its hits and misses, in the manifest
        (``cache``; not compared on resume). Nothing without a cache."""
        from votabench.scoring.usage import cache_counts

        where, rd = self.cfg.cache, self.run_dir
        if rd is None or where is None:
            return
        manifest = rd.read_manifest()
        if manifest is not None:
            counts = cache_counts(self.records) or {"hits": 0, "misses": 0, "cached_outputs": 0}
            rd.write_manifest(manifest.model_copy(update={"cache": {"dir": where, **counts}}))


def _hashes(provenance: Any) -> dict[str, Any]:
    """The hashes of a recorded model provenance: what a resume compares (its folders may move)."""
    if not isinstance(provenance, dict):
        return {}
    return {k: v for k, v in provenance.items() if k.endswith("sha256")}


def run(cfg: RunConfig, out_dir: Path | None = None, **kwargs: Any) -> RunResult:
    """Run ``cfg`` (see :class:`Runner`)."""
    return Runner(cfg, out_dir, **kwargs).run()
