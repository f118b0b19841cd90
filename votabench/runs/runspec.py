"""The eval stage's spec: :class:`RunConfig`, everything that decides a run's results, and the executor
options that ``eval`` and ``collect`` share.

Each option is declared once here, with its default and help (:func:`votabench.spec.option`): the
``eval`` command's options are generated from these fields, the manifest records a ``RunConfig``, and a
resume compares the fields not marked ``compared=False``. Nothing heavy is imported here (the run records
import it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral
from typing import Any, Literal, get_args

from votabench.errors import VotabenchError
from votabench.spec import Cli, option, same_as
from votabench.vocab import DEFAULT_OBSERVATION, OBSERVATION_MODES

# How the policy reads an episode's goal: the benchmark's human instruction, or the template wording of the
# same goal (the wording of the train episodes): planning told apart from reading the wording.
GoalWording = Literal["human", "template"]
GOAL_WORDINGS: tuple[str, ...] = get_args(GoalWording)


class RunError(VotabenchError):
    """A run cannot start or resume (bad options, a run directory of another run, ...)."""


@dataclass
class ExecutorOptions:
    """Where episodes run (see :mod:`votabench.runner.executors`): this process, worker processes, or Ray
    actors. None of it changes results: a resumed run may change executor."""

    executor: str = option(
        "local",
        "local (this process, or --workers processes) | ray (actors on a Ray cluster).",
        compared=False,
    )
    # None: start a local Ray; "auto" or "host:port": join a cluster
    ray_address: str | None = option(
        None, "Ray cluster to join (auto, host:port, ray://...); default: start a local Ray.", compared=False
    )
    ray_workers: int = option(
        2,
        "Ray actors, each with one backend and one policy (and judge) replica.",
        cli=Cli(min=1),
        compared=False,
    )
    ray_cpus_per_worker: float = option(
        1.0, "CPUs per Ray actor (fractions allowed).", cli=Cli(min=0), compared=False
    )
    ray_gpus_per_worker: float = option(
        0.0, "GPUs per Ray actor (fractions allowed, e.g. 0.5: two per GPU).", cli=Cli(min=0), compared=False
    )
    ray_in_flight: int = option(
        2,
        "Calls queued per Ray actor (back-pressure); each call runs up to `lanes` episodes.",
        cli=None,
        compared=False,
    )

    def __post_init__(self) -> None:
        check_executor(self)


def check_executor(o: Any) -> None:
    """The executor options of ``o`` (an :class:`ExecutorOptions` or a :class:`RunConfig`) are valid."""
    if o.executor not in ("local", "ray"):
        raise RunError(f"executor must be one of local, ray, not {o.executor!r}")
    if o.ray_workers < 1 or o.ray_in_flight < 1:
        raise RunError("ray_workers and ray_in_flight must be >= 1")
    for name in ("ray_cpus_per_worker", "ray_gpus_per_worker"):
        value = getattr(o, name)
        if not (isinstance(value, (int, float)) and 0 <= value < math.inf):
            raise RunError(f"{name} must be a number >= 0 (fractions allowed), not {value!r}")


@dataclass
class RunConfig:
    """Everything that decides a run's results (and is written to its manifest)."""

    policy: str = option(
        help="A registered policy (see `votabench list`) or module:Class.", cli=Cli(flags=("--policy", "-p"))
    )
    # The constructor options (eval builds them from --model, --policy-arg, ...); recorded without secrets.
    policy_args: dict[str, Any] = option(factory=dict, help="Options of the policy's constructor.", cli=None)
    split: str = option("seen", "seen | unseen | train")
    # The selection: the manifest records the selected episode ids (compared on resume) instead.
    types: list[str] | None = option(
        None,
        'Task types to keep, comma-separated or repeated: heat,cool, "Heat & Place" or an ALFRED task type.',
        compared=False,
    )
    limit: int | None = option(
        None, "Run only the first N selected episodes.", cli=Cli(min=0), compared=False
    )
    episodes: list[str] | None = option(
        None, "Episode ids, comma-separated or repeated; @FILE reads one id per line.", compared=False
    )
    lanes: int = option(
        16, "Episodes in flight (one batched policy call per step).", cli=Cli(min=1), compared=False
    )
    workers: int = option(
        0, "Worker processes (for heavy backends); 0 = this process.", cli=Cli(min=0), compared=False
    )
    seed: int = option(0, "Layout seed (also given to policies that take one).", cli=Cli(show_default=True))
    backend: str = option("symbolic", "symbolic | ai2thor")
    rules: str = option(
        "reference", "Rule flags: reference | strict | free, or e.g. reference:slice_requires_knife=true."
    )
    goal_wording: GoalWording = option(
        "human",
        "human (the episode's instruction) | template (the template wording of the same goal, as train "
        "episodes have it: a diagnostic view, which `votabench submit` refuses).",
    )
    # On the command line "not given": what an hf checkpoint records, else text.
    observation: str = option(
        DEFAULT_OBSERVATION,
        "text | image | both | none (default: what an hf checkpoint records, else text)",
        cli=Cli(default=None),
    )
    # On the command line a number, 0 meaning None (no limit).
    step_timeout: float | None = option(
        300.0,
        "Seconds a policy call may take; 0 = no limit (the call runs inline).",
        cli=Cli(min=0, type=float),
    )
    episode_timeout: float | None = option(None, "Seconds an episode may take.")
    # Stop the run after this many consecutive episodes ended on infrastructure errors (0: never).
    max_infra_errors: int = option(
        20,
        "Stop after this many consecutive episodes fail on infrastructure errors; 0 = never.",
        cli=Cli(min=0),
        compared=False,
    )
    executor: str = same_as(ExecutorOptions, "executor")
    ray_address: str | None = same_as(ExecutorOptions, "ray_address")
    ray_workers: int = same_as(ExecutorOptions, "ray_workers")
    ray_cpus_per_worker: float = same_as(ExecutorOptions, "ray_cpus_per_worker")
    ray_gpus_per_worker: float = same_as(ExecutorOptions, "ray_gpus_per_worker")
    ray_in_flight: int = same_as(ExecutorOptions, "ray_in_flight")

    def __post_init__(self) -> None:
        if self.lanes < 1:
            raise RunError("lanes must be >= 1")
        if self.workers < 0:
            raise RunError("workers must be >= 0")
        check_executor(self)
        if self.max_infra_errors < 0:
            raise RunError("max_infra_errors must be >= 0 (0 = never stop early)")
        bad = _non_finite(self.policy_args)
        if bad:  # NaN would fail every request (or silently sample garbage); refuse it before the run
            raise RunError(f"policy option {bad[0]}={bad[1]!r} is not a finite number")
        if self.limit is not None and self.limit < 0:
            raise RunError("limit must be >= 0")
        if self.goal_wording not in GOAL_WORDINGS:
            choices = ", ".join(GOAL_WORDINGS)
            raise RunError(f"goal_wording must be one of {choices}, not {self.goal_wording!r}")
        if self.observation not in OBSERVATION_MODES:
            raise RunError(f"observation must be one of {', '.join(OBSERVATION_MODES)}")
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
