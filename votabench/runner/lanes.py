"""The lane loop: up to ``lanes`` episodes in flight in one process, one batched policy call per step.

Policy calls run in a watchdog thread (``_Caller``) so a hanging call can be abandoned after
``step_timeout``; a batch that raises is retried lane by lane to isolate the culprit.
"""

from __future__ import annotations

import functools
import queue
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from votabench.data.models import Episode
from votabench.errors import VotabenchError, is_infra_error
from votabench.loop.session import EpisodeSession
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
from votabench.runner.config import RunConfig, RunError, _one_line, make_backend, worded
from votabench.runs.records import EndReason, EpisodeRecord, ErrorKind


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


def run_lanes(
    cfg: RunConfig,
    policy: Policy,
    episodes: Sequence[Episode],
    emit: Callable[[EpisodeRecord], None],
    should_stop: Callable[[], bool] = lambda: False,
    *,
    backends: list[Any] | None = None,
    stats: dict[str, int] | None = None,
) -> None:
    """The lane loop: keep up to ``cfg.lanes`` episodes in flight, one ``policy.act`` per runner step.

    A caller that runs several batches in one worker (a Ray actor) passes its own ``backends`` (kept, not
    rebuilt per batch) and ``stats`` (so only the worker's very first reset counts as a setup check)."""
    pending = list(reversed(worded(cfg, episodes)))
    backends = [] if backends is None else backends
    lanes: list[_Lane | None] = [None] * min(cfg.lanes, len(episodes))
    caller = _Caller()
    stats = {} if stats is None else stats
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
                    reason: EndReason = "timeout" if isinstance(out, PolicyTimeout) else "error"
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
        reason: EndReason = "timeout" if isinstance(e, PolicyTimeout) else "error"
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
            r = caller.call(functools.partial(policy.act, [inp]), cfg.step_timeout, should_stop)
            outs.append(coerce_outputs(r, 1)[0])
        except KeyboardInterrupt:
            raise
        except Exception as e:
            outs.append(e)
    return outs, time.perf_counter() - t0
