"""The Policy protocol: batch-first, so local models batch and HTTP policies keep requests in flight."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from votabench.backends.base import Observation
    from votabench.data.models import Episode


@dataclass(frozen=True)
class HistoryItem:
    """One earlier planner output of the episode, as the prompt shows it."""

    step: str  # the parsed skill text (e.g. "find apple"), "done", or "" for an invalid output
    feedback: str  # "success " / "failed because <msg>"


@dataclass
class AgentInput:
    """What a policy gets for one lane at one runner step."""

    lane: int
    episode: Episode
    observation: Observation
    history: list[HistoryItem]
    # The simulator's true state, offered only to privileged policies (the expert); model policies must
    # ignore it. None where the backend has no symbolic state.
    privileged: Any = None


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


@runtime_checkable
class Policy(Protocol):
    name: str

    def reset(self, episodes: Sequence[Episode]) -> None: ...

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]: ...


@runtime_checkable
class SamplingPolicy(Policy, Protocol):
    """A policy that can propose several candidate steps (the tree-search collector uses this)."""

    def sample(self, inp: AgentInput, k: int, temperature: float) -> list[PolicyOutput]: ...


@dataclass
class JudgeRequest:
    """One candidate step to score: the paper's process-reward inputs."""

    episode: Episode
    history: list[HistoryItem]
    step: str
    executed: bool  # r_env: the step executed successfully
    feedback: str
    state_text: str  # describe() of the state the step led to
    image: Any = None
    privileged: Any = None  # true state after the step, for the oracle judge only


@runtime_checkable
class Judge(Protocol):
    """Scores candidate steps 1-5 for goal progress (None when no score could be extracted). Batch-first."""

    name: str

    def score(self, requests: Sequence[JudgeRequest]) -> list[float | None]: ...
