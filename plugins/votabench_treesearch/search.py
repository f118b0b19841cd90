"""The tree-search collector: episodes in, SFT rows and action/state preference pairs out.

Resumable by episode (see :mod:`votabench_treesearch.store`), parallel over episodes in worker
processes (each builds its own backend, policy and judge from their registry names; they die with the
collecting process), and budgeted per episode (nodes, judge calls, wall time). A failing episode is
recorded with its error and the run goes on, except when a process's very first episode fails on a
votabench error (missing simulator data, say): that is a setup problem every episode would meet, so
the collection stops at once with its message.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Generator, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from votabench.data.models import Episode
from votabench.errors import VotabenchError
from votabench.loop.workers import die_with_parent, soft_interrupts
from votabench.policies.base import is_privileged, views
from votabench.policies.provenance import JUDGE_KEY as JUDGE_PROVENANCE
from votabench.policies.provenance import KEY as PROVENANCE
from votabench.policies.provenance import judge_provenance, policy_provenance
from votabench.runs.records import git_commit, package_versions
from votabench.vocab import DEFAULT_OBSERVATION
from votabench.wording import opt
from votabench.world.rules import Rules
from votabench_treesearch.config import CollectConfig, Observation, SearchConfig
from votabench_treesearch.extract import EpisodeRows, build_rows, rows_recipe
from votabench_treesearch.ray_options import ray_options
from votabench_treesearch.store import CollectError, CollectManifest, CollectStore
from votabench_treesearch.tree import SearchResult, search_episode


@dataclass(frozen=True)
class PartsSpec:
    """How a process builds its backend, policy and judge (names and keyword options: picklable)."""

    policy: str
    judge: str
    backend: str = "symbolic"
    policy_args: dict[str, Any] = field(default_factory=dict)
    judge_args: dict[str, Any] = field(default_factory=dict)
    backend_args: dict[str, Any] = field(default_factory=dict)


@dataclass
class Parts:
    backend: Any
    policy: Any
    judge: Any
    policy_name: str
    judge_name: str
    rules: Rules  # the one Rules of the backends and of the episodes' sessions
    renderer: Any = None
    started: bool = False  # an episode of this process got past its start (set by run_episode)
    observation: str = DEFAULT_OBSERVATION  # what the search backend renders (every backend of a batch)


class StartupError(CollectError):
    """A process's first episode failed on a setup problem (missing simulator data, ...): stop."""


_NO_IMAGE: dict[str, Observation] = {"text": "text", "image": "none", "both": "text", "none": "none"}


class NodeRenderer:
    """Images of chosen states only: a second backend restores a node's snapshot and observes it.

    Rendering every candidate (what the search backend would do with image observations) costs far
    more than the search itself; the policy and the rows need the images of expanded nodes only.
    """

    def __init__(self, backend: Any, seed: int) -> None:
        self.backend, self.seed = backend, seed
        self._episode: str | None = None

    def __call__(self, episode: Episode, snapshot: Any) -> Any:
        if self._episode != episode.id:
            self.backend.reset(episode, self.seed)
            self._episode = episode.id
        self.backend.restore(snapshot)
        return self.backend.observe().image


def backend_options(spec: PartsSpec, rules: Rules, observation: str) -> dict[str, Any]:
    """A search backend's options: the spec's, rendering ``observation``, under the resolved ``rules``
    (the very object the episodes' sessions apply)."""
    return {"observation": observation, **spec.backend_args, "rules": rules}


def build_parts(spec: PartsSpec, cfg: SearchConfig) -> Parts:
    from votabench import registry

    rules = Rules.resolve(spec.backend_args.get("rules"))
    wants_image = cfg.observation in ("image", "both")
    renderer = None
    observation = cfg.observation
    if wants_image and cfg.render == "nodes":
        image_backend = registry.backends.create(
            spec.backend, **{**backend_options(spec, rules, "image"), "observation": "image"}
        )
        if callable(getattr(image_backend, "observe", None)):
            renderer = NodeRenderer(image_backend, cfg.seed)
            observation = _NO_IMAGE[cfg.observation]
    backend = registry.backends.create(spec.backend, **backend_options(spec, rules, observation))
    policy = registry.policies.create(spec.policy, **spec.policy_args)
    judge = registry.judges.create(spec.judge, **spec.judge_args)
    if not callable(getattr(policy, "sample", None)):
        from votabench.errors import VotabenchError

        raise VotabenchError(
            f"policy {spec.policy!r} cannot sample candidates (it has no sample(input, k, temperature)); "
            "the tree search needs a SamplingPolicy"
        )
    return Parts(
        backend,
        policy,
        judge,
        getattr(policy, "name", spec.policy),
        getattr(judge, "name", spec.judge),
        rules,
        renderer,
        observation=observation,
    )


@dataclass
class EpisodeOutcome:
    """What a worker sends back for one episode (picklable)."""

    rows: EpisodeRows
    record: dict[str, Any]


def _reset_parts(parts: Parts, episode: Episode) -> None:
    if hasattr(parts.policy, "reset"):
        parts.policy.reset(views([episode]))  # a policy never gets the episode's plan
    if callable(getattr(parts.judge, "reset", None)):  # optional for judges: per-episode caches
        parts.judge.reset(views([episode]))  # a judge gets the plan only in its privileged requests


def _error_outcome(episode: Episode, e: BaseException, t0: float) -> EpisodeOutcome:
    return EpisodeOutcome(
        EpisodeRows(),
        {
            "episode_id": episode.id,
            "task_type": episode.task_type,
            "status": "error",
            "error": f"{type(e).__name__}: {e}",
            "traceback": "".join(traceback.format_exception(e, limit=8)),
            "stats": {"total_s": time.perf_counter() - t0},
            "n_sft": 0,
            "n_action": 0,
            "n_state": 0,
            "path": [],
        },
    )


def run_episode(parts: Parts, episode: Episode, cfg: SearchConfig) -> EpisodeOutcome:
    """Search one episode and build its rows; an exception becomes a recorded error."""
    t0 = time.perf_counter()
    try:
        _reset_parts(parts, episode)
        result = search_episode(
            parts.backend, episode, parts.policy, parts.judge, cfg, parts.renderer, rules=parts.rules
        )
        rows = build_rows(result, cfg, parts.judge_name, parts.policy_name)
    except Exception as e:
        if isinstance(e, VotabenchError) and not parts.started:
            backend = getattr(parts.backend, "name", type(parts.backend).__name__)
            raise StartupError(f"the collection cannot start episodes (backend {backend!r}): {e}") from None
        parts.started = True
        return _error_outcome(episode, e, t0)
    parts.started = True
    return EpisodeOutcome(rows, _record(result, rows))


def sample_batch(policy: Any, inputs: Sequence[Any], k: int, temperature: float) -> list[Any]:
    """``k`` samples per input: one ``policy.sample_batch`` call where the policy has one (a local
    model then generates for every input in one batch), else one ``sample`` per input."""
    batched = getattr(policy, "sample_batch", None)
    if callable(batched):
        outs = list(batched(list(inputs), k, temperature))
        if len(outs) != len(inputs):
            raise RuntimeError(f"sample_batch gave {len(outs)} answers for {len(inputs)} inputs")
        return outs
    return [policy.sample(inp, k, temperature) for inp in inputs]


@dataclass
class _Active:
    episode: Episode
    backend: Any
    steps: Any  # the episode's search generator
    request: Any  # its pending SampleRequest
    t0: float
    # The episode's own time: its search code's runs and its share of each round's sampling. Its wall
    # time (since t0) also holds the other episodes' work done meanwhile: summed over a batch of width w,
    # it counted the run about w times, all of the excess as "other".
    own_s: float = 0.0


def run_batched(
    parts: Parts, episodes: Iterable[Episode], cfg: SearchConfig, width: int, make_backend: Callable[[], Any]
) -> Iterable[EpisodeOutcome]:
    """Search up to ``width`` episodes at once in this process, batching their sampling requests.

    Each round, every active episode's pending request (all nodes of its current level) goes into one
    :func:`sample_batch` call; the episodes then go on to their next request or finish, and new ones
    start in their place. Outcomes come out as episodes finish (not in input order). The policy time of
    a round is shared among the episodes in proportion to their inputs, and an episode's ``total_s`` is
    its own time (:attr:`_Active.own_s`), so the episodes' times add up to the run's, not w times it.
    """
    from votabench_treesearch.tree import search_steps

    queue = iter(episodes)
    free = [parts.backend] + [make_backend() for _ in range(width - 1)]
    active: list[_Active] = []
    done: list[EpisodeOutcome] = []

    def advance(a: _Active, answer: Any) -> None:
        t = time.perf_counter()
        try:
            a.request = next(a.steps) if answer is None else a.steps.send(answer)
            a.own_s += time.perf_counter() - t
            return
        except StopIteration as stop:
            a.own_s += time.perf_counter() - t
            stop.value.stats.total_s = a.own_s
            try:
                rows = build_rows(stop.value, cfg, parts.judge_name, parts.policy_name)
                done.append(EpisodeOutcome(rows, _record(stop.value, rows)))
            except Exception as e:
                done.append(_error_outcome(a.episode, e, a.t0))
        except Exception as e:
            done.append(_error_outcome(a.episode, e, a.t0))
        active.remove(a)
        free.append(a.backend)

    while True:
        while free:
            ep = next(queue, None)
            if ep is None:
                break
            a = _Active(ep, free.pop(), None, None, time.perf_counter())
            active.append(a)
            try:
                _reset_parts(parts, ep)
                a.steps = search_steps(
                    a.backend,
                    ep,
                    parts.judge,
                    cfg,
                    parts.renderer,
                    rules=parts.rules,
                    level_batch=True,
                    privileged=is_privileged(parts.policy),
                )
            except Exception as e:
                active.remove(a)
                free.append(a.backend)
                done.append(_error_outcome(ep, e, a.t0))
                continue
            advance(a, None)
        yield from done
        done.clear()
        if not active:
            return
        round_ = list(active)
        inputs = [inp for a in round_ for inp in a.request.inputs]
        t0 = time.perf_counter()
        try:
            outs = sample_batch(parts.policy, inputs, cfg.k, cfg.temperature)
        except Exception as e:  # the policy broke: the episodes of this round fail, the run goes on
            for a in round_:
                done.append(_error_outcome(a.episode, e, a.t0))
                active.remove(a)
                free.append(a.backend)
            continue
        dt = time.perf_counter() - t0
        i = 0
        for a in round_:
            n = len(a.request.inputs)
            a.request.stats.policy_s += dt * n / max(1, len(inputs))
            a.own_s += dt * n / max(1, len(inputs))
            answer, i = outs[i : i + n], i + n
            advance(a, answer)


def _record(result: SearchResult, rows: EpisodeRows) -> dict[str, Any]:
    return {
        "episode_id": result.episode.id,
        "task_type": result.episode.task_type,
        "status": result.status,
        "error": None,
        "path": [ps.chosen.step for ps in result.path],
        "stats": result.stats.to_dict(),
        "n_sft": len(rows.sft),
        "n_action": len(rows.action),
        "n_state": len(rows.state),
    }


# Worker-process globals: built once per process by the pool initializer.
_WORKER: tuple[Parts, SearchConfig] | None = None


def _worker_init(spec: PartsSpec, cfg: SearchConfig, parent_pid: int) -> None:
    global _WORKER
    die_with_parent(parent_pid)  # a killed collector must not leave its workers searching
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent decides
    _WORKER = (build_parts(spec, cfg), cfg)


def _worker_run(episode: Episode) -> EpisodeOutcome:
    assert _WORKER is not None, "worker used before its initializer ran"
    parts, cfg = _WORKER
    return run_episode(parts, episode, cfg)


class TreeSearchCollector:
    """Collects preference data by step-wise tree search (registered as collector ``treesearch``)."""

    name = "treesearch"

    def __init__(
        self,
        policy: str = "noisy-expert",
        judge: str = "oracle",
        *,
        backend: str = "symbolic",
        policy_args: dict[str, Any] | None = None,
        judge_args: dict[str, Any] | None = None,
        backend_args: dict[str, Any] | None = None,
        config: SearchConfig | dict[str, Any] | None = None,
        workers: int = 0,
        episode_batch: int = 1,
        executor: str = "local",
        ray: dict[str, Any] | None = None,
    ) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
            raise ValueError(f"workers={workers!r} must be an integer >= 0 (0: this process)")
        if episode_batch < 1:
            raise ValueError(f"episode_batch={episode_batch!r} must be >= 1")
        if episode_batch > 1 and workers > 0:
            from votabench_treesearch.config import SearchConfigError

            raise SearchConfigError(
                f"{opt(f'--episode-batch {episode_batch}', f'episode_batch={episode_batch}')} batches "
                f"episodes in this process: use it with {opt('--workers 0', 'workers=0')}"
            )
        self.episode_batch = episode_batch
        if executor not in ("local", "ray"):
            raise ValueError(f"executor={executor!r} must be one of local, ray")
        self.executor = executor
        self.ray = ray_options(ray)  # address (None: a local Ray), workers, cpus/gpus_per_worker, in_flight
        self.config = config if isinstance(config, SearchConfig) else SearchConfig.from_dict(config or {})
        self.spec = PartsSpec(
            policy, judge, backend, dict(policy_args or {}), dict(judge_args or {}), dict(backend_args or {})
        )
        self.workers = workers
        self._stop_asked = False

    def manifest(self, split: str) -> CollectManifest:
        s = self.spec
        config = CollectConfig.of(
            self.config, split=split, policy=s.policy, policy_args=_public_args(s.policy_args),
            judge=s.judge, judge_args=_public_args(s.judge_args), backend=s.backend,
            backend_args=_public_args(s.backend_args), workers=self.workers,
            episode_batch=self.episode_batch, executor=self.executor,
        )  # fmt: skip
        recipe = rows_recipe(self.config.observation)  # read by the trainer
        # model file and chat-template hashes of a policy or judge that runs a model (the hf plugin's)
        models = {
            PROVENANCE: policy_provenance(s.policy, s.policy_args),
            JUDGE_PROVENANCE: judge_provenance(s.judge, s.judge_args),
        }
        manifest = CollectManifest(
            config=config, recipe=recipe, packages=package_versions(), git_commit=git_commit()
        )
        return manifest.model_copy(update={k: v for k, v in models.items() if v})

    def collect(
        self,
        episodes: Sequence[Episode],
        out: str | Path,
        *,
        split: str | None = None,
        resume: bool = False,
        on_episode: Callable[[dict[str, Any]], None] | None = None,
        on_start: Callable[[int, int], None] | None = None,
    ) -> dict[str, Any]:
        """Search every episode not yet recorded in ``out``; return the summary over all recorded ones.

        ``on_start(n_todo, n_already_done)`` is called once, ``on_episode(record)`` after each episode.
        """
        split = split or (episodes[0].split if episodes else "train")
        # Mistyped options fail here, before the output folder or any worker process exists.
        from votabench import registry

        registry.policies.check_options(self.spec.policy, self.spec.policy_args)
        registry.judges.check_options(self.spec.judge, self.spec.judge_args)
        # In-process parts are built first too: a rejected option value leaves no folder and no progress bar.
        in_process = self.workers == 0 and self.executor == "local"
        parts = build_parts(self.spec, self.config) if in_process else None
        if self.executor == "ray":  # a Ray cluster that does not answer fails in seconds, leaving no folder
            from votabench.runner.ray_executor import check_ray_address

            check_ray_address(self.ray.get("address"))
        store = CollectStore(out, self.manifest(split), resume=resume)
        t0 = time.perf_counter()
        interrupted = False
        try:
            done = store.done_ids()
            todo = [e for e in episodes if e.id not in done]
            if on_start is not None:
                on_start(len(todo), len(episodes) - len(todo))

            def write(outcome: EpisodeOutcome) -> None:
                rec = store.write(outcome.rows, outcome.record)
                if on_episode is not None:
                    on_episode(rec)

            if self.executor == "ray":
                with self._interrupts():
                    self._run_ray(todo, write)
            else:
                with self._interrupts(), contextlib.closing(self._outcomes(todo, parts)) as outcomes:
                    for outcome in outcomes:
                        write(outcome)
        except KeyboardInterrupt:
            interrupted = True
            raise
        finally:
            wall = time.perf_counter() - t0
            wanted = {e.id for e in episodes}
            summary = summarize([r for r in store.records if r["episode_id"] in wanted], wall_s=wall)
            summary["workers"] = self.workers
            summary["interrupted"] = interrupted
            store.write_summary(summary)
            store.close()
        return summary

    @contextlib.contextmanager
    def _interrupts(self) -> Iterator[None]:
        """With worker processes, Ctrl-C and SIGTERM only ask the loop to stop (a second one stops at once):
        a KeyboardInterrupt raised at an arbitrary point could leave a future's lock held, and the pool's
        shutdown would then wait forever. Alone in this process (workers=0) a Ctrl-C interrupts at once."""
        self._stop_asked = False
        if self.workers == 0 and self.executor == "local":
            yield
            return

        def stop() -> None:
            self._stop_asked = True

        with soft_interrupts(stop, lambda: self._stop_asked):
            yield

    def _run_ray(self, todo: list[Episode], write: Callable[[EpisodeOutcome], None]) -> None:
        """Episodes on Ray actors (one backend, policy and judge replica each); this process writes.

        An actor that dies is replaced and its episode searched again once on another actor, then
        recorded as an error; Ctrl-C drains the searches in flight (unfinished ones are not recorded,
        so --resume searches them)."""
        if not todo:
            return
        from votabench.runner.ray_executor import ActorPool, ray_session

        o = self.ray
        with ray_session(o["address"]) as ray:
            pool: ActorPool[Episode] = ActorPool(
                ray,
                CollectWorker,
                (self.spec, self.config),
                workers=o["workers"],
                cpus=o["cpus_per_worker"],
                gpus=o["gpus_per_worker"],
                in_flight=o["in_flight"],
            )

            def on_result(worker: str, episodes: list[Episode], result: Any) -> None:
                outcomes, error = result
                for outcome in outcomes:
                    write(outcome)
                if error is not None:
                    raise StartupError(error)

            def on_lost(ep: Episode, why: str) -> None:
                write(EpisodeOutcome(EpisodeRows(), {**_crash_record(ep, RuntimeError(why)), "error": why}))

            pool.run(todo, 1, on_result, on_lost, lambda: self._stop_asked)
        if self._stop_asked:
            raise KeyboardInterrupt

    def _outcomes(self, todo: list[Episode], parts: Any = None) -> Generator[EpisodeOutcome, None, None]:
        if not todo:
            return
        if parts is not None:
            if self.episode_batch > 1:
                from votabench import registry

                spec, obs, rules = self.spec, parts.observation, parts.rules

                def make_backend() -> Any:
                    return registry.backends.create(spec.backend, **backend_options(spec, rules, obs))

                yield from run_batched(parts, todo, self.config, self.episode_batch, make_backend)
                return
            for ep in todo:
                yield run_episode(parts, ep, self.config)
            return
        # spawn, not fork: the parent may run threads (the progress bar) that fork would copy mid-lock.
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=ctx,
            initializer=_worker_init,
            initargs=(self.spec, self.config, os.getpid()),
        ) as pool:
            queue = iter(todo)
            inflight: dict[Future[EpisodeOutcome], Episode] = {}

            def died(ep: Episode | None, e: BaseException) -> CollectError:
                # A worker died (killed, out of memory): stop without recording the episodes in flight,
                # so that --resume searches them again.
                where = f" while searching {ep.id}" if ep is not None else ""
                return CollectError(
                    f"a worker process died{where} ({e}); "
                    f"the finished episodes are saved: rerun with {opt('--resume', 'resume=True')}"
                )

            def fill() -> None:
                for ep in queue:
                    try:
                        inflight[pool.submit(_worker_run, ep)] = ep
                    except BrokenProcessPool as e:  # the pool broke before its futures said so
                        raise died(None, e) from None
                    if len(inflight) >= 2 * self.workers:
                        break

            try:
                fill()
                while inflight:
                    finished, _ = wait(inflight, timeout=0.2, return_when=FIRST_COMPLETED)
                    if self._stop_asked:
                        raise KeyboardInterrupt
                    for fut in finished:
                        ep = inflight.pop(fut)
                        try:
                            outcome = fut.result()
                        except BrokenProcessPool as e:
                            raise died(ep, e) from None
                        except StartupError:
                            raise
                        except Exception as e:  # an episode's result could not come back (unpicklable)
                            outcome = EpisodeOutcome(EpisodeRows(), _crash_record(ep, e))
                        yield outcome
                    fill()
            except BaseException:
                # Interrupted (Ctrl-C, SIGTERM), stopping on an error, or closed by the consumer: the episodes
                # in flight are not recorded (a resume searches them again); end their workers now.
                # (No fut.cancel(): Python 3.11's pool then fails setting BrokenProcessPool on a cancelled
                # future, in a thread that prints its traceback.)
                procs: dict[int, Any] = getattr(pool, "_processes", None) or {}
                for proc in list(procs.values()):
                    proc.terminate()
                raise


class CollectWorker:
    """A Ray actor (see :meth:`TreeSearchCollector._run_ray`): its parts are built on its first episode."""

    def __init__(self, spec: PartsSpec, cfg: SearchConfig) -> None:
        self.spec, self.cfg = spec, cfg
        self.parts: Parts | None = None
        self._stop = threading.Event()

    def run(self, episodes: list[Episode]) -> tuple[list[EpisodeOutcome], str | None]:
        out: list[EpisodeOutcome] = []
        try:
            if self.parts is None:
                self.parts = build_parts(self.spec, self.cfg)
            for ep in episodes:
                if self._stop.is_set():
                    break
                out.append(run_episode(self.parts, ep, self.cfg))
        except Exception as e:  # a setup problem every episode would meet: stop the collection
            return out, str(e) if isinstance(e, StartupError) else f"{type(e).__name__}: {e}"
        return out, None

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        for part in (self.parts.policy, self.parts.judge) if self.parts is not None else ():
            close = getattr(part, "close", None)
            if callable(close):
                close()


def _crash_record(ep: Episode, e: BaseException) -> dict[str, Any]:
    return {
        "episode_id": ep.id,
        "task_type": ep.task_type,
        "status": "error",
        "error": f"worker failed: {type(e).__name__}: {e}",
        "stats": {},
        "n_sft": 0,
        "n_action": 0,
        "n_state": 0,
        "path": [],
    }


def _public_args(args: dict[str, Any]) -> dict[str, Any]:
    """Options as recorded: credentials left out, URLs redacted, known secret values masked."""
    from votabench.runs.redact import scrub_options

    return scrub_options(args)


def summarize(records: list[dict[str, Any]], wall_s: float | None = None) -> dict[str, Any]:
    """Totals over episode records: success rate, nodes, pairs per episode, judge calls, time split."""
    n = len(records)
    succ = [r for r in records if r["status"] == "success"]
    status: dict[str, int] = {}
    for r in records:
        status[r["status"]] = status.get(r["status"], 0) + 1

    def total(key: str) -> float:
        return float(sum(r.get("stats", {}).get(key, 0) or 0 for r in records))

    search_s = total("total_s")
    env_s, policy_s, judge_s = total("env_s"), total("policy_s"), total("judge_s")
    nodes = total("nodes")
    by_type: dict[str, dict[str, Any]] = {}
    for r in records:
        t = by_type.setdefault(r["task_type"], {"n": 0, "success": 0})
        t["n"] += 1
        t["success"] += r["status"] == "success"
    return {
        "n_episodes": n,
        "n_success": len(succ),
        "success_rate": len(succ) / n if n else 0.0,
        "status": status,
        "by_type": by_type,
        "n_sft": sum(r["n_sft"] for r in records),
        "n_action_pairs": sum(r["n_action"] for r in records),
        "n_state_pairs": sum(r["n_state"] for r in records),
        "action_pairs_per_episode": sum(r["n_action"] for r in succ) / len(succ) if succ else 0.0,
        "state_pairs_per_episode": sum(r["n_state"] for r in succ) / len(succ) if succ else 0.0,
        "mean_path_length": sum(len(r["path"]) for r in succ) / len(succ) if succ else 0.0,
        "nodes": int(nodes),
        "nodes_per_episode": nodes / n if n else 0.0,
        "candidates": int(total("candidates")),
        "judge_calls": int(total("judge_calls")),
        "time_s": {
            "search": search_s,
            "env": env_s,
            "policy": policy_s,
            "judge": judge_s,
            "other": max(0.0, search_s - env_s - policy_s - judge_s),
        },
        "nodes_per_search_second": nodes / search_s if search_s else 0.0,
        "wall_s": wall_s,
        "errors": [
            {"episode_id": r["episode_id"], "error": r["error"]} for r in records if r["status"] == "error"
        ],
    }
