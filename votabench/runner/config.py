"""Run configuration and the factories that build a run's parts from registry names.

The same factories serve every executor: the local loop, worker processes and Ray actors all build
their policy and backends here, from the options recorded in the run's manifest.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from numbers import Integral
from typing import Any, cast

from votabench.data.models import Episode
from votabench.errors import VotabenchError
from votabench.policies.base import Policy
from votabench.vocab import OBSERVATION_MODES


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
    # Where episodes run (see votabench.runner.executors): "local" (this process, or ``workers``
    # processes) or "ray" (actors on a Ray cluster). Not compared on resume: a run may change executor.
    executor: str = "local"
    ray_address: str | None = None  # None: start a local Ray; "auto" or "host:port": join a cluster
    ray_workers: int = 2  # actors, each with one backend and one policy replica
    ray_cpus_per_worker: float = 1.0
    ray_gpus_per_worker: float = 0.0
    ray_in_flight: int = 2  # calls queued per actor (back-pressure); each call runs up to ``lanes`` episodes

    def __post_init__(self) -> None:
        if self.lanes < 1:
            raise RunError("lanes must be >= 1")
        if self.workers < 0:
            raise RunError("workers must be >= 0")
        if self.executor not in ("local", "ray"):
            raise RunError(f"executor must be one of local, ray, not {self.executor!r}")
        if self.ray_workers < 1 or self.ray_in_flight < 1:
            raise RunError("ray_workers and ray_in_flight must be >= 1")
        for name in ("ray_cpus_per_worker", "ray_gpus_per_worker"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value < math.inf):
                raise RunError(f"{name} must be a number >= 0 (fractions allowed), not {value!r}")
        if self.max_infra_errors < 0:
            raise RunError("max_infra_errors must be >= 0 (0 = never stop early)")
        bad = _non_finite(self.policy_args)
        if bad:  # NaN would fail every request (or silently sample garbage); refuse it before the run
            raise RunError(f"policy option {bad[0]}={bad[1]!r} is not a finite number")
        if self.limit is not None and self.limit < 0:
            raise RunError("limit must be >= 0")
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


def policy_factory(name: str, args: dict[str, Any] | None = None) -> Callable[..., Any]:
    """The factory of a policy (registry name or ``module:Class``), checked to take the options ``args``
    (the registry's one option rule)."""
    from votabench.registry import RegistryError, policies

    factory = policies.get(name)  # an unknown name stays the registry's error
    try:
        policies.check_options(name, args or {})
    except RegistryError as e:
        raise RunError(str(e)) from None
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
    return cast(Policy, policy)  # checked above: it has act(); the Protocol's other parts are optional


def policy_accepts(name: str, option: str) -> bool:
    from votabench.registry import policies

    return policies.accepts(name, option)


def make_backend(cfg: RunConfig) -> Any:
    from votabench.registry import backends

    try:
        return backends.create(cfg.backend, rules=cfg.rules, observation=cfg.observation)
    except VotabenchError:
        raise
    except Exception as e:  # a backend that cannot start is a setup problem, not an episode's failure
        raise RunError(f"cannot start backend {cfg.backend!r}: {_one_line(e)}") from e


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}".strip().splitlines()[0][:500] if str(e) else type(e).__name__
