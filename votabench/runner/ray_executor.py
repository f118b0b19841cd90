"""The Ray executor: episodes on actors across a Ray cluster, records back to the one writer (the driver).

Ray is imported here only, and only when ``--executor ray`` is chosen (``import votabench`` never
imports it). Each actor holds one backend set and one policy replica, built from the registry name and
options recorded in the manifest (as a worker process does), and runs the same lane loop
(:func:`votabench.runner.lanes.run_lanes`) over the chunks of episodes it is sent.

* **Back-pressure**: at most ``ray_in_flight`` calls are queued per actor; each call carries up to
  four times ``lanes`` episodes and returns their finished records.
* **Faults**: an actor that dies (killed, out of memory, node lost) is replaced; the episodes of its
  calls in flight go back to the queue once, to run on another actor, and when they lose a second actor
  they are recorded as infra errors (``error_kind="infra"``, run again by ``--resume``). No episode is
  recorded twice: an actor's records only count when its call returns.
* **Stopping**: Ctrl-C on the driver tells every actor to stop after its current step (a control
  method outside the actor's one-at-a-time queue) and drains the calls in flight; episodes that did not
  finish are not recorded, so ``--resume`` runs them (with any executor).

:class:`ActorPool` is the reusable part (the tree-search collector runs its episodes through it too).
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import threading
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict
from typing import Any, Generic, TypeVar

from votabench.data.models import Episode
from votabench.runner.config import RunConfig, RunError, _one_line, make_policy, policy_factory
from votabench.runner.executors import Job, WorkerStats, lost_record
from votabench.runner.lanes import run_lanes
from votabench.runs.records import EpisodeRecord, encode_record

T = TypeVar("T")
CHUNK_LANE_SETS = 4  # episodes per call: up to this many times the lanes
CLOSE_TIMEOUT_S = 10.0  # how long a finished run waits for its actors' close() before killing them
MAX_ATTEMPTS = 2  # an episode whose actor died is retried once on another actor, then recorded as infra


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RunError("the ray executor needs Ray: pip install 'votabench[ray]'") from None
    return ray


PROBE_TIMEOUT_S = 5.0  # how long a cluster's address may take to answer before the run gives up on it
# An HTTP/2 client preface and an empty SETTINGS frame: a gRPC server (Ray's GCS, the Ray Client server)
# answers with its own SETTINGS frame (frame type 4, the fourth byte of the frame header).
_H2_HELLO = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
_H2_SETTINGS = 4


def resolve_ray_address(address: str | None) -> str | None:
    """The address ``ray.init(address)`` would join (``RAY_ADDRESS`` wins, ``auto`` finds the cluster
    this machine last started), or None where it would start a local Ray."""
    ray = import_ray()
    try:
        services = ray._private.services
        resolved: str | None = services.get_ray_address_from_environment(address, None)
    except ConnectionError as e:  # "auto" and no cluster found
        raise RunError(f"no running Ray cluster to join at {address!r}: {_one_line(e)}") from None
    except (AttributeError, TypeError):  # another Ray's internals: only the obvious resolution
        env = os.environ.get("RAY_ADDRESS", "").strip()
        resolved = env or (None if address == "auto" else address)
    return resolved


def check_ray_address(address: str | None, timeout: float = PROBE_TIMEOUT_S) -> None:
    """Fail within ``timeout`` seconds, with one line, when ``address`` names no Ray cluster that answers.

    Ray itself keeps retrying an address that does not answer for many minutes, printing only its
    connection warnings; this checks first that something there speaks gRPC (as Ray's GCS and its Ray
    Client server do). None (a local Ray) is not checked.
    """
    resolved = resolve_ray_address(address)
    if resolved is None:
        return
    from urllib.parse import urlsplit

    try:
        parts = urlsplit(resolved if "://" in resolved else f"//{resolved}")
        host, port = parts.hostname, parts.port
    except ValueError:  # a port that is not a number
        host, port = None, None
    where = f"the Ray cluster at {resolved!r}"
    if not host or port is None:
        raise RunError(f"cannot reach {where}: give HOST:PORT, ray://HOST:PORT or auto")
    try:
        with socket.create_connection((host, port), timeout=timeout) as conn:
            conn.settimeout(timeout)
            conn.sendall(_H2_HELLO)
            header = b""
            while len(header) < 4 and (more := conn.recv(9 - len(header))):
                header += more
    except socket.gaierror:
        raise RunError(f"cannot reach {where}: unknown host {host!r}") from None
    except TimeoutError:
        raise RunError(f"cannot reach {where}: no answer within {timeout:g} s") from None
    except OSError as e:
        why = (e.strerror or type(e).__name__).lower()
        raise RunError(f"cannot reach {where}: {why} (is a Ray head running there?)") from None
    if len(header) < 4 or header[3] != _H2_SETTINGS:
        raise RunError(f"cannot reach {where}: the server there is not Ray (it does not speak gRPC)")


@contextlib.contextmanager
def ray_session(address: str | None) -> Iterator[Any]:
    """Ray, connected: an existing session is used as it is; else join ``address`` (None: start a local
    Ray) and shut down again at the end. An address that does not answer fails in seconds
    (:func:`check_ray_address`)."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    import logging

    check_ray_address(address)

    try:
        ray.init(address=address, include_dashboard=False, logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as e:
        where = f"the Ray cluster at {address!r}" if address else "a local Ray"
        raise RunError(f"cannot start or reach {where}: {_one_line(e)}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


class ActorPool(Generic[T]):
    """``workers`` actors of ``actor_cls(*args)`` that take chunks of tasks (``actor.run(chunk)``).

        ``on_result(worker, chunk, result)`` gets what a call returned; ``on_lost(task, why)`` is told of a
        task that lost ``MAX_ATTEMPTS`` actors. Actors must have ``run(chunk)``, ``stop()`` (called outside
    their one-at-a-time queue) and ``close()`` (called once every call has returned).
    """

    def __init__(
        self,
        ray: Any,
        actor_cls: type,
        args: tuple[Any, ...],
        *,
        workers: int,
        cpus: float,
        gpus: float,
        in_flight: int,
    ) -> None:
        self.ray = ray
        self.remote = ray.remote(
            num_cpus=cpus, num_gpus=gpus, max_restarts=0, concurrency_groups={"control": 1}
        )(actor_cls)
        self.args = args
        self.n = workers
        self.in_flight = in_flight
        self.prefix = f"votabench-{uuid.uuid4().hex[:8]}"  # named, so operators (and tests) can find them
        self.actors: dict[int, Any] = {}
        self._next = 0
        self.deaths = 0
        # What a call of a dead (or unreachable) actor raises; ActorUnavailableError is newer than Ray 2.9.
        self.died_errors: tuple[type[BaseException], ...] = tuple(
            e
            for e in (ray.exceptions.RayActorError, getattr(ray.exceptions, "ActorUnavailableError", None))
            if e is not None
        )

    def _start_actor(self) -> int:
        aid, self._next = self._next, self._next + 1
        self.actors[aid] = self.remote.options(name=f"{self.prefix}-{aid}").remote(*self.args)
        return aid

    def run(
        self,
        tasks: Sequence[T],
        chunk: int,
        on_result: Callable[[str, list[T], Any], None],
        on_lost: Callable[[T, str], None],
        should_stop: Callable[[], bool],
    ) -> None:
        ray = self.ray
        queue: deque[tuple[T, int]] = deque((t, 0) for t in tasks)
        inflight: dict[Any, tuple[int, list[tuple[T, int]]]] = {}
        load: dict[int, int] = {}
        for _ in range(min(self.n, max(1, math.ceil(len(tasks) / chunk)))):
            load[self._start_actor()] = 0
        stopping = False
        try:
            while True:
                if should_stop() and not stopping:
                    stopping = True  # no new calls; actors stop after their current step; drain
                    for actor in self.actors.values():
                        actor.stop.options(concurrency_group="control").remote()
                if not stopping:
                    self._submit(queue, inflight, load, chunk)
                if not inflight:
                    break
                ready, _ = ray.wait(list(inflight), num_returns=1, timeout=0.2)
                for ref in ready:
                    aid, items = inflight.pop(ref)
                    load[aid] = load.get(aid, 1) - 1
                    try:
                        result = ray.get(ref)
                    except self.died_errors as e:
                        self._died(aid, e, load, stopping)
                        for task, attempts in items:
                            if attempts + 1 < MAX_ATTEMPTS:
                                if not stopping:  # a stopped run leaves it unrecorded: --resume runs it
                                    queue.appendleft((task, attempts + 1))
                            else:
                                on_lost(task, f"its Ray workers died twice (last: {_one_line(e)})")
                        continue
                    on_result(f"ray-{aid}", [t for t, _ in items], result)
            # Every call returned: let the actors release their policies (HTTP clients, model memory).
            closing = [actor.close.remote() for actor in self.actors.values()]
            with contextlib.suppress(Exception):
                ray.wait(closing, num_returns=len(closing), timeout=CLOSE_TIMEOUT_S)
        finally:
            for actor in self.actors.values():
                with contextlib.suppress(Exception):
                    ray.kill(actor, no_restart=True)
            self.actors.clear()

    def _submit(
        self, queue: deque[tuple[T, int]], inflight: dict[Any, Any], load: dict[int, int], chunk: int
    ) -> None:
        # Least loaded first (a replacement actor starts empty, so retried tasks tend to go elsewhere).
        for aid in sorted(self.actors, key=lambda a: load.get(a, 0)):
            while queue and load.get(aid, 0) < self.in_flight:
                # A retried task goes alone: a chunk-mate that kills its actor must not take it along again.
                n = 1 if queue[0][1] else min(chunk, len(queue))
                items = [queue.popleft() for _ in range(n)]
                ref = self.actors[aid].run.remote([t for t, _ in items])
                inflight[ref] = (aid, items)
                load[aid] = load.get(aid, 0) + 1

    def _died(self, aid: int, e: BaseException, load: dict[int, int], stopping: bool) -> None:
        actor = self.actors.pop(aid, None)
        if actor is None:
            return  # already replaced (several of its calls fail alike)
        load.pop(aid, None)
        self.deaths += 1
        with contextlib.suppress(Exception):
            self.ray.kill(actor, no_restart=True)
        if self.deaths > 4 * self.n + 8:  # not one bad node: every replacement dies too
            raise RunError(f"Ray workers keep dying ({self.deaths} so far; last: {_one_line(e)})")
        if not stopping:
            load[self._start_actor()] = 0


class EvalWorker:
    """A Ray actor: one policy replica and the lane loop's backends, kept across the chunks it runs."""

    def __init__(self, cfg_dict: dict[str, Any]) -> None:
        self.cfg = RunConfig(**cfg_dict)
        self.policy: Any = None
        self.backends: list[Any] = []  # one per lane, kept across calls (a simulator starts once)
        self.stats: dict[str, int] = {}  # only this actor's very first reset is a setup check
        self._stop = threading.Event()

    def run(self, episodes: list[Episode]) -> tuple[list[str], str | None]:
        """Encoded records of the episodes that finished, and an error that must stop the run."""
        out: list[str] = []
        try:
            if self.policy is None:
                self.policy = make_policy(self.cfg.policy, self.cfg.policy_args, cache=self.cfg.cache)
            run_lanes(
                self.cfg,
                self.policy,
                episodes,
                lambda rec: out.append(encode_record(rec)[0]),
                self._stop.is_set,
                backends=self.backends,
                stats=self.stats,
            )
        except BaseException as e:  # a setup problem (the policy or backend cannot start): stop the run
            return out, _one_line(e)
        return out, None

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        close = getattr(self.policy, "close", None)
        if callable(close):
            close()


class RayExecutor:
    """``cfg.ray_workers`` :class:`EvalWorker` actors; the driver writes every record."""

    name = "ray"

    def run(self, job: Job) -> None:
        cfg = job.cfg
        policy_factory(cfg.policy, cfg.policy_args)  # a bad name or option fails here, not once per actor
        stats = WorkerStats()
        with ray_session(cfg.ray_address) as ray:
            pool: ActorPool[Episode] = ActorPool(
                ray,
                EvalWorker,
                (asdict(cfg),),
                workers=cfg.ray_workers,
                cpus=cfg.ray_cpus_per_worker,
                gpus=cfg.ray_gpus_per_worker,
                in_flight=cfg.ray_in_flight,
            )
            # A call's lanes drain at its end (it returns when its last episode does), so a call carries
            # several lane sets (CHUNK_LANE_SETS); small enough still that every actor gets work.
            per_call = math.ceil(len(job.todo) / (cfg.ray_workers * cfg.ray_in_flight))
            chunk = max(1, min(CHUNK_LANE_SETS * cfg.lanes, per_call))

            def on_result(worker: str, episodes: list[Episode], result: Any) -> None:
                lines, error = result
                for line in lines:  # what finished before an error still counts
                    rec = EpisodeRecord.model_validate_json(line)
                    job.emit(rec)
                    stats.count(worker, rec)
                if error is not None:
                    raise RunError(f"Ray worker {worker} failed: {error}")

            def on_lost(episode: Episode, why: str) -> None:
                job.emit_lost(lost_record(cfg, episode, why))

            try:
                pool.run(job.todo, chunk, on_result, on_lost, job.should_stop)
            finally:
                job.stats.update(stats.to_dict(self.name))
                job.stats["replaced_workers"] = pool.deaths
