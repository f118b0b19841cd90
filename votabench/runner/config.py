"""The factories that build a run's parts from registry names (the run's spec, :class:`RunConfig`, is
declared in :mod:`votabench.runs.runspec` and re-exported here).

The same factories serve every executor: the local loop, worker processes and Ray actors all build
their policy and backends here, from the options recorded in the run's manifest.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, cast

from votabench.data.models import Episode
from votabench.errors import VotabenchError
from votabench.policies.base import Policy
from votabench.runs.runspec import ExecutorOptions, RunConfig, RunError

__all__ = [
    "ExecutorOptions", "RunConfig", "RunError", "make_backend", "make_policy", "policy_accepts",
    "policy_factory", "select_episodes", "worded",
]  # fmt: skip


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


def worded(cfg: RunConfig, episodes: Sequence[Episode]) -> list[Episode]:
    """The episodes as the policy (and the backend's observation) meet them: with ``goal_wording``
    "template", each one's instruction replaced by the template wording of its goal. The manifest's
    selection and its hash stay the data's episodes; the goal checker reads the goal, not the words."""
    if cfg.goal_wording == "human":
        return list(episodes)
    from votabench.data.build import with_template_goal

    return [with_template_goal(e) for e in episodes]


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
