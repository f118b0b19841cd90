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
* **Determinism.** The same config and seed give the same records (in any lane count, on any executor),
  given a deterministic policy.

Modules: :mod:`~votabench.runner.config` (RunConfig, factories), :mod:`~votabench.runner.writer` (the
run directory), :mod:`~votabench.runner.lanes` (the lane loop), :mod:`~votabench.runner.executors`
(local, processes; :mod:`~votabench.runner.ray_executor` for Ray, imported only when chosen) and
:mod:`~votabench.runner.core` (the driver).
"""

from votabench.runner.config import (
    RunConfig,
    RunError,
    make_backend,
    make_policy,
    policy_accepts,
    policy_factory,
    select_episodes,
)
from votabench.runner.core import Runner, RunResult, run
from votabench.runner.executors import EXECUTORS, Executor, Job, LocalExecutor, ProcessExecutor
from votabench.runner.lanes import PolicyTimeout, coerce_outputs, run_lanes
from votabench.runner.writer import (
    EPISODES,
    MANIFEST,
    RETRIED,
    SUMMARY,
    RunDir,
    default_out_dir,
    read_records,
)

__all__ = [
    "EPISODES",
    "EXECUTORS",
    "MANIFEST",
    "RETRIED",
    "SUMMARY",
    "Executor",
    "Job",
    "LocalExecutor",
    "PolicyTimeout",
    "ProcessExecutor",
    "RunConfig",
    "RunDir",
    "RunError",
    "RunResult",
    "Runner",
    "coerce_outputs",
    "default_out_dir",
    "make_backend",
    "make_policy",
    "policy_accepts",
    "policy_factory",
    "read_records",
    "run",
    "run_lanes",
    "select_episodes",
]
