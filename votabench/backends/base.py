"""The Backend contract: what the session, the env, the runner and the collector need from a simulator.

A backend **executes skills and reports facts**; it applies no loop rule. It does not detect ``done``,
count outputs against the 25-output limit, build the ``success `` / ``failed because <message>``
feedback string, or repeat the previous feedback after a raising step: all of that is
:class:`votabench.loop.session.EpisodeSession`'s (``votabench.loop.session.step_feedback`` builds the
  feedback,
for the session and the tree-search collector alike).

The contract, field by field (a new backend, e.g. the AI2-THOR plugin, fills exactly these):

``reset(episode, seed) -> Observation``
    Start the episode; ``Observation.feedback`` is ``""`` and ``step_index`` 0.
``step(skill_text) -> StepResult``
    Execute ONE skill text, as it is (the reference dispatches the unstripped text by prefix). Never
    raises on bad text: an undispatchable text is ``outcome="invalid"``. It may raise on a broken
    simulator; then the step did not happen (the backend must be as before the call).
``goal_satisfied() -> bool`` and ``goal_report() -> GoalReport``
    The goal check on the current state, and which conditions hold (``GoalReport``), in words; the
    record's goal-condition counts (GC, docs/metrics.md) come from the report.
``describe() -> str``
    Natural-language text of the current state (the world-model objective's target).
``snapshot() -> Snapshot`` and ``restore(snap) -> None``
    An exact copy of the episode's state and a return to it (cheap on the symbolic backend; the tree
    search restores thousands of times).

:class:`StepResult` fields:

* ``outcome``: ``"success"`` (the skill did it, a put that fell back to dropping the object included),
  ``"failed"`` (the skill returned a failure message, as the reference's executor returns one),
  ``"invalid"`` (the text is no skill the evaluator can dispatch: the reference asserts there) or
  ``"raised"`` (a dispatched skill raised in the reference, e.g. a faucet with no sink basin in view,
  after it may have changed the world). The session treats ``invalid`` and ``raised`` as the
  reference's swallowed exception (stale feedback, first-output drop).
* ``message``: the reference's exact message; ``""`` on success (a put fallback included).
* ``observation``: of the state after the step, with ``feedback=""`` (the session fills it in) and
  ``step_index`` = skill steps the backend executed.
* ``reason``: why, in words (``"it is inside the closed fridge"``); ``""`` when the backend cannot say.
  On a put fallback it says what failed before the drop.
* ``category``: the failure class for error analysis (:data:`Category`); ``None`` where the backend
  cannot classify (AI2-THOR).
* ``skill`` / ``target``: the parsed skill and the iTHOR name it named; ``None`` when unknown.
* ``dropped``: ``put down`` dropped the held object on the floor (no receptacle found first, or the
  reference's fallback after a failed put).
* ``put_fallback``: the failed put's message when the fallback dropped the object, else ``None``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, Protocol, TypeAlias, runtime_checkable

if TYPE_CHECKING:
    from PIL.Image import Image

    from votabench.data.models import Episode

StepOutcome = Literal["success", "failed", "invalid", "raised"]
STEP_OUTCOMES: tuple[StepOutcome, ...] = ("success", "failed", "invalid", "raised")
# The symbolic world's failure classes (votabench.world.skills): "ok" on success; "invalid": not a skill;
# "unknown_object": nothing of that name; "affordance": the object cannot do that; "dependency": a
# precondition is unmet; "redundant": already in that state; "exception": the reference would raise.
Category = Literal["ok", "invalid", "unknown_object", "affordance", "dependency", "redundant", "exception"]
# Opaque to callers: only the backend (and episode) that made a snapshot can restore it.
Snapshot: TypeAlias = Any
CATEGORIES: tuple[Category, ...] = (
    "ok",
    "invalid",
    "unknown_object",
    "affordance",
    "dependency",
    "redundant",
    "exception",
)


@dataclass(frozen=True)
class Observation:
    """What a planner may see after a step (never the true state or the expert plan)."""

    instruction: str
    feedback: str  # feedback string of the last step ("" before the first step; the session sets it)
    object_words: tuple[str, ...]  # the prompt's Object List: natural words, sorted
    step_index: int  # number of planner outputs so far
    visible_text: str | None = None  # natural-language text of what is visible, when asked for
    image: Image | None = None  # rendered schematic, when asked for


@dataclass(frozen=True, slots=True)
class StepResult:
    """What executing one skill text did (see the module docstring for each field's contract)."""

    outcome: StepOutcome
    message: str  # the reference's exact message; "" on success
    observation: Observation
    reason: str = ""
    category: Category | None = None
    skill: str | None = None
    target: str | None = None
    dropped: bool = False
    put_fallback: str | None = None

    def __post_init__(self) -> None:
        if self.outcome not in STEP_OUTCOMES:
            raise ValueError(f"StepResult.outcome={self.outcome!r}: one of {', '.join(STEP_OUTCOMES)}")

    @property
    def success(self) -> bool:
        """The skill succeeded (the reference: no message)."""
        return self.outcome == "success"

    @property
    def raised(self) -> bool:
        """The reference's executor would have raised here (an invalid text or a raising skill)."""
        return self.outcome in ("invalid", "raised")


@dataclass(frozen=True, slots=True)
class GoalCondition:
    """One goal condition, in words, and whether it holds."""

    condition: str  # "a potato slice is in a sink"
    satisfied: bool


@dataclass(frozen=True, slots=True)
class GoalReport:
    """Which goal conditions hold on a state: the one shape backends, the session, the env and the
    records (``EpisodeRecord.goal_failures`` = ``failures``) use."""

    conditions: tuple[GoalCondition, ...]

    @property
    def satisfied(self) -> bool:
        return all(c.satisfied for c in self.conditions)

    @property
    def failures(self) -> tuple[str, ...]:
        """The conditions that do not hold, in words."""
        return tuple(c.condition for c in self.conditions if not c.satisfied)

    @property
    def n_met(self) -> int:
        """How many conditions hold (the numerator of the episode's GC)."""
        return sum(c.satisfied for c in self.conditions)


@runtime_checkable
class Backend(Protocol):
    """A simulator of VoTa-Bench episodes (see the module docstring for the contract)."""

    name: str

    def reset(self, episode: Episode, seed: int = 0) -> Observation: ...

    def step(self, skill_text: str) -> StepResult: ...

    def goal_satisfied(self) -> bool: ...

    def goal_report(self) -> GoalReport: ...

    def describe(self) -> str: ...

    def snapshot(self) -> Snapshot: ...

    def restore(self, snap: Snapshot) -> None: ...
