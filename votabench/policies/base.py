"""The Policy protocol: batch-first, so local models batch and HTTP policies keep requests in flight.

What a policy sees is :class:`AgentInput`: an :class:`EpisodeView` (the episode without its answer:
no upstream expert plan, no plan length, no step-by-step descriptions, no structured goal), the
observation and the history. Only a **privileged** policy (class attribute ``privileged = True``: the
expert, replay, the collector's noisy expert) also gets :class:`Privileged`: the whole episode, its
upstream plan included, and the simulator's true state. ``Policy.reset`` gets views too. Judges follow
the same rule (:class:`JudgeRequest`, :class:`JudgePrivileged`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable

from votabench.data.models import Episode, Split

if TYPE_CHECKING:
    from votabench.backends.base import Observation
    from votabench.world.state import WorldState


@dataclass(frozen=True, slots=True)
class EpisodeView:
    """The episode as a non-privileged policy may know it: what the benchmark's prompt could show."""

    id: str  # "<trial_id>#<repeat_idx>": a key for per-episode state and seeds
    split: Split
    task_type: str  # the ALFRED task type, e.g. "pick_heat_then_place_in_recep"
    type_label: str  # the paper's column label, e.g. "Heat & Place"
    scene: int
    room_type: str
    instruction: str
    instruction_source: Literal["human", "template"]

    @classmethod
    def of(cls, episode: Episode | EpisodeView) -> EpisodeView:
        if isinstance(episode, EpisodeView):
            return episode
        e = episode
        return cls(
            e.id,
            e.split,
            e.task_type,
            e.type_label,
            e.scene,
            e.room_type,
            e.instruction,
            e.instruction_source,
        )


@dataclass(frozen=True, slots=True)
class Privileged:
    """What only privileged policies get: the whole episode (upstream expert plan and goal parameters
    included) and the simulator's true state (None where the backend has none, e.g. AI2-THOR)."""

    episode: Episode
    state: WorldState | None = None


def is_privileged(part: object) -> bool:
    """Whether a policy or a judge declared itself privileged (``privileged = True`` on the class or
    instance)."""
    return getattr(part, "privileged", False) is True


def views(episodes: Sequence[Episode | EpisodeView]) -> list[EpisodeView]:
    """The episodes as ``Policy.reset`` gets them."""
    return [EpisodeView.of(e) for e in episodes]


@dataclass(frozen=True)
class HistoryItem:
    """One earlier planner output of the episode, as the prompt shows it."""

    step: str  # the parsed skill text (e.g. "find apple"), "done", or "" for an invalid output
    feedback: str  # "success " / "failed because <msg>"


@dataclass
class AgentInput:
    """What a policy gets for one lane at one runner step."""

    lane: int
    episode: EpisodeView  # an Episode given here is reduced to its view: the plan never rides along
    observation: Observation
    history: list[HistoryItem]
    # Only for privileged policies (the runner and the collector pass it to no other); else None.
    privileged: Privileged | None = None

    def __post_init__(self) -> None:
        if isinstance(self.episode, Episode):
            self.episode = EpisodeView.of(self.episode)


@dataclass
class PolicyOutput:
    """A policy's answer for one lane: the step text to execute and what produced it."""

    step: str  # skill text for the env, e.g. "pick up apple"; contains "done" to stop
    raw: str | None = None  # raw model response, kept in the record
    meta: dict[str, Any] = field(default_factory=dict)  # retries, token counts, latency, ...
    error: str | None = None  # a recorded failure (network error, unparsable output): the step is invalid
    # The error is the infrastructure's (network, a server's 5xx after retries), not the model's answer: the
    # runner ends the episode as a retryable infra error instead of counting an invalid step.
    infra: bool = False


def coerce_output(value: object) -> PolicyOutput:
    """A policy's answer for one lane as a well-typed PolicyOutput, before anything is executed: the one
    home of this rule (the runner and the session both use it). A step text is a PolicyOutput with that
    step; anything ill-typed is the policy's bug, kept as an invalid output with the error said."""
    if isinstance(value, str):
        return PolicyOutput(step=value)
    if not isinstance(value, PolicyOutput):
        return PolicyOutput(
            step="", error=f"policy returned {type(value).__name__}, not a PolicyOutput or text"
        )
    meta = value.meta if isinstance(value.meta, dict) else {}
    error = value.error if value.error is None or isinstance(value.error, str) else repr(value.error)
    raw = value.raw if isinstance(value.raw, str) else None
    if not isinstance(value.step, str):
        return PolicyOutput(
            step="", raw=raw, meta=meta, error=error or f"step is {type(value.step).__name__}, not str"
        )
    if value.raw is not None and raw is None:
        return PolicyOutput(
            step="", meta=meta, error=error or f"policy output's raw is {type(value.raw).__name__}, not str"
        )
    return PolicyOutput(step=value.step, raw=raw, meta=meta, error=error, infra=value.infra is True)


@runtime_checkable
class Policy(Protocol):
    name: str

    def reset(self, episodes: Sequence[EpisodeView]) -> None: ...

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]: ...


@runtime_checkable
class SamplingPolicy(Policy, Protocol):
    """A policy that can propose several candidate steps (the tree-search collector uses this)."""

    def sample(self, inp: AgentInput, k: int, temperature: float) -> list[PolicyOutput]: ...


@dataclass(frozen=True, slots=True)
class JudgePrivileged:
    """What only privileged judges get (``privileged = True``: the collector's oracle): the whole episode
    (upstream expert plan and goal parameters included) and independent copies of the simulator's true
    state before and after the step (None where the backend has none, e.g. AI2-THOR)."""

    episode: Episode
    before: WorldState | None = None
    after: WorldState | None = None


@dataclass
class JudgeRequest:
    """One candidate step to score: the paper's process-reward inputs, as a planner could know them."""

    episode: EpisodeView  # an Episode given here is reduced to its view: the plan never rides along
    history: list[HistoryItem]
    step: str
    executed: bool  # r_env: the step executed successfully
    feedback: str
    state_text: str  # describe() of the state the step led to
    image: Any = None
    # Only for privileged judges (the collector passes it to no other); else None.
    privileged: JudgePrivileged | None = None

    def __post_init__(self) -> None:
        if isinstance(self.episode, Episode):
            self.episode = EpisodeView.of(self.episode)


@runtime_checkable
class Judge(Protocol):
    """Scores candidate steps 1-5 for goal progress (None when no score could be extracted). Batch-first.

    A judge sees what a planner could know (:class:`JudgeRequest`: the episode's view, the history, the
    step and its result); only a judge that declares ``privileged = True`` (:func:`is_privileged`) also
    gets :class:`JudgePrivileged`. An optional ``reset(episodes)`` gets views, as ``Policy.reset`` does.
    """

    name: str

    def score(self, requests: Sequence[JudgeRequest]) -> list[float | None]: ...
