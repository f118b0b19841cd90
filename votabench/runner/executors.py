"""Executors: where a run's episodes are simulated. The driver (:class:`~votabench.runner.core.Runner`)
stays the one writer of the run directory whatever the executor; executors only hand records back.

* ``local``: the lane loop in this process (``workers`` 0 or 1).
* processes: ``workers`` > 1 local processes, each with its own policy, backends and lanes.
* ``ray``: actors on a Ray cluster (:mod:`votabench.runner.ray_executor`, imported only when chosen;
  :func:`votabench.runner.core.make_executor` picks one).
"""

from __future__ import annotations

import os
import queue
import signal
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from votabench.data.models import Episode
from votabench.loop.session import EpisodeSession
from votabench.loop.workers import abandoned_running, die_with_parent
from votabench.policies.base import Policy
from votabench.runner.config import RunConfig, RunError, _one_line, make_policy, policy_factory
from votabench.runner.lanes import run_lanes
from votabench.runs.records import EpisodeRecord, encode_record

EXECUTORS = ("local", "ray")


@dataclass
class Job:
    """What an executor gets from the driver: the episodes to run and where their records go.

    ``emit`` writes a record (and counts it toward the early stop on infrastructure errors);
    ``emit_lost`` writes the record of an episode its worker lost (not counted: they come all at once).
    An executor fills ``stats`` (per-worker throughput) for the manifest.
    """

    cfg: RunConfig
    todo: list[Episode]
    emit: Callable[[EpisodeRecord], None]
    emit_lost: Callable[[EpisodeRecord], None]
    should_stop: Callable[[], bool]
    stats: dict[str, Any] = field(default_factory=dict)


class Executor(Protocol):
    name: str

    def run(self, job: Job) -> None:
        """Run ``job.todo``, emitting one record per episode, until done or ``job.should_stop()``."""


def lost_record(cfg: RunConfig, episode: Episode, why: str) -> EpisodeRecord:
    """The record of an episode its worker lost: an infra error, run again by ``--resume``."""
    s = EpisodeSession(None, episode, seed=cfg.seed, rules=cfg.rules)  # type: ignore[arg-type]
    s.fail("error", why, "infra")
    return s.record()


class WorkerStats:
    """Episodes and wall time per worker, as the manifest records them."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.workers: dict[str, dict[str, Any]] = {}

    def count(self, worker: str, rec: EpisodeRecord) -> None:
        w = self.workers.setdefault(worker, {"episodes": 0, "first_s": time.monotonic() - self.t0})
        w["episodes"] += 1
        w["last_s"] = time.monotonic() - self.t0

    def to_dict(self, name: str) -> dict[str, Any]:
        wall = time.monotonic() - self.t0
        out = {
            k: {"episodes": w["episodes"], "episodes_per_s": round(w["episodes"] / wall, 3) if wall else 0.0}
            for k, w in self.workers.items()
        }
        n = sum(w["episodes"] for w in self.workers.values())
        return {
            "executor": name,
            "wall_s": round(wall, 3),
            "episodes": n,
            "episodes_per_s": round(n / wall, 3) if wall else 0.0,
            "workers": out,
        }


class LocalExecutor:
    """The lane loop in this process, with the policy the driver built (or was given)."""

    name = "local"

    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def run(self, job: Job) -> None:
        stats = WorkerStats()

        def emit(rec: EpisodeRecord) -> None:
            job.emit(rec)
            stats.count("local", rec)

        try:
            run_lanes(job.cfg, self.policy, job.todo, emit, should_stop=job.should_stop)
        finally:
            job.stats.update(stats.to_dict(self.name))


class ProcessExecutor:
    """``cfg.workers`` local processes, each with its own policy, backends and lanes; records come back
    here so that only the driver writes the run directory."""

    name = "processes"

    def run(self, job: Job) -> None:
        import multiprocessing as mp

        cfg, todo = job.cfg, job.todo
        policy_factory(cfg.policy, cfg.policy_args)  # a bad name or option fails here, not N times
        ctx = mp.get_context("spawn")
        results: Any = ctx.Queue()
        stop = ctx.Event()
        n = min(cfg.workers, len(todo))
        shares = [[e.id for e in todo[i::n]] for i in range(n)]
        me = os.getpid()
        procs = [
            ctx.Process(target=_worker_main, args=(asdict(cfg), ids, i, results, stop, me), daemon=True)
            for i, ids in enumerate(shares)
        ]
        for p in procs:
            p.start()
        pending = {i: set(ids) for i, ids in enumerate(shares)}
        running = set(range(n))
        by_id = {e.id: e for e in todo}
        stats = WorkerStats()
        try:
            while running:
                if job.should_stop():
                    stop.set()
                try:
                    worker, payload = results.get(timeout=0.2)
                except queue.Empty:
                    for i in list(running):
                        if not procs[i].is_alive() and results.empty():
                            running.discard(i)
                            if not stop.is_set():
                                # A crashed worker (segfault, OOM kill) must not drop its episodes from the
                                # denominator, nor pass them off as the model's failures.
                                code = procs[i].exitcode
                                why = (
                                    f"worker process {i} exited with code {code} "
                                    "before finishing this episode"
                                )
                                for eid in sorted(pending[i]):
                                    job.emit_lost(lost_record(cfg, by_id[eid], why))
                                pending[i].clear()
                    continue
                if payload is None:
                    running.discard(worker)
                elif isinstance(payload, str) and payload.startswith("!"):
                    stop.set()
                    raise RunError(f"worker {worker} failed: {payload[1:]}")
                else:
                    rec = EpisodeRecord.model_validate_json(payload)
                    pending[worker].discard(rec.episode_id)
                    job.emit(rec)
                    stats.count(f"process-{worker}", rec)
        finally:
            stop.set()
            for p in procs:
                p.join(timeout=5)
                if p.is_alive():
                    p.terminate()
            job.stats.update(stats.to_dict(self.name))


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
        policy = make_policy(cfg.policy, cfg.policy_args, cache=cfg.cache)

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
        if abandoned_running():  # a call still inside the policy: finalizing would abort (exit_process)
            results.close()
            results.join_thread()  # what was put reaches the parent first
            os._exit(0)
