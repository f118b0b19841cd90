"""The default backend: the embedded symbolic VoTa-Bench world (``votabench.world``).

``SymbolicBackend(rules="reference", observation="text")``. ``step`` executes ONE skill text and never
raises on bad text; it counts skill steps (``Observation.step_index``) but applies no loop rule
(``done``, the 25-output limit, the feedback string, stale feedback): that is
:class:`votabench.loop.session.EpisodeSession`'s job. It fills the typed
:class:`~votabench.backends.base.StepResult`: its ``category`` comes from :mod:`votabench.world.skills`;
``outcome="raised"`` where the reference's evaluator raises on a dispatched skill (the faucet's missing
sink basin).
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from votabench.backends.base import GoalCondition, GoalReport, Observation, StepOutcome, StepResult
from votabench.vocab import DEFAULT_OBSERVATION, OBSERVATION_MODES
from votabench.world.describe import describe as _describe
from votabench.world.goals import Goal, goal_for
from votabench.world.layout import InitialWorld, build_world
from votabench.world.layout_file import world_from_dict, world_to_dict
from votabench.world.rules import Rules
from votabench.world.skills import Outcome, execute
from votabench.world.state import WorldState

if TYPE_CHECKING:
    from votabench.data.models import Episode

_CACHE_SIZE = 4096


class SymbolicBackend:
    """Backend protocol over :class:`~votabench.world.state.WorldState`."""

    name = "symbolic"

    def __init__(
        self,
        rules: str | Rules | dict[str, Any] | None = "reference",
        observation: str = DEFAULT_OBSERVATION,
        layout: str | Path | dict[str, Any] | None = None,
    ) -> None:
        if observation not in OBSERVATION_MODES:
            raise ValueError(f"observation={observation!r}: choose one of {', '.join(OBSERVATION_MODES)}")
        self.rules = Rules.resolve(rules)
        self.observation = observation
        self._pinned = _load_layout(layout) if layout is not None else None
        self._worlds: OrderedDict[tuple[str, int], InitialWorld] = OrderedDict()
        self._goals: dict[tuple[str, int], tuple[InitialWorld, Goal]] = {}
        self._state: WorldState | None = None
        self._goal: Goal | None = None
        self.episode: Episode | None = None
        self._last_step: str | None = None

    # ------------------------------------------------------------------ protocol
    def reset(
        self, episode: Episode, seed: int = 0, layout: str | Path | dict[str, Any] | None = None
    ) -> Observation:
        """Start ``episode`` with the layout of ``seed`` (or a pinned layout file / dict)."""
        world = (
            _load_layout(layout) if layout is not None else self._pinned or self.initial_world(episode, seed)
        )
        self.episode = episode
        self._state = world.new_state(self.rules)
        self._goal = self._goal_of(episode, world)
        self._last_step = None
        return self._observe()

    def _goal_of(self, episode: Episode, world: InitialWorld) -> Goal:
        key = (episode.id, id(world))
        hit = self._goals.get(key)
        if hit is not None and hit[0] is world:
            return hit[1]
        goal = goal_for(episode, world.layout)
        if len(self._goals) >= _CACHE_SIZE:
            self._goals.clear()
        self._goals[key] = (world, goal)  # the world is kept alive with its key
        return goal

    def initial_world(self, episode: Episode, seed: int = 0) -> InitialWorld:
        """The (cached) initial world of (episode, seed) under this backend's rules."""
        key = (episode.id, seed)
        world = self._worlds.get(key)
        if world is None:
            from votabench.data import load_scene

            world = build_world(episode, load_scene(episode.scene), seed, self.rules)
            self._worlds[key] = world
            if len(self._worlds) > _CACHE_SIZE:
                self._worlds.popitem(last=False)
        return world

    def step(self, skill_text: str) -> StepResult:
        """Execute one skill text. If anything raises (the renderer out of memory, a bug), the step did not
        happen: its count and outcome are restored, so the backend stays in step with the session, and
        with rendered observations (where a frame costs ~1000x a snapshot) the whole world too."""
        state = self._require()
        last_step, n_steps, last_success = self._last_step, state.n_steps, state.last_success
        snap = state.snapshot() if self.observation in ("image", "both") else None
        try:
            return self._step(state, skill_text)
        except BaseException:
            if snap is not None:
                state.restore(snap)
            state.n_steps, state.last_success, self._last_step = n_steps, last_success, last_step
            raise

    def _step(self, state: WorldState, skill_text: str) -> StepResult:
        state.n_steps += 1
        out = execute(state, skill_text)
        state.last_success = out.success
        self._last_step = skill_text if isinstance(skill_text, str) else repr(skill_text)
        return StepResult(
            outcome=_outcome(out),
            message=out.message,
            observation=self._observe(),
            reason=out.reason,
            category=out.category,  # type: ignore[arg-type]  # skills' categories are base.Category
            skill=out.skill,
            target=out.target,
            dropped=out.dropped,
            put_fallback=out.put_fallback,
        )

    def goal_satisfied(self) -> bool:
        return self._require_goal().verify(self._require())

    def goal_report(self) -> GoalReport:
        """Which goal conditions hold on the current state."""
        state, goal = self._require(), self._require_goal()
        return GoalReport(tuple(GoalCondition(c.surface(), c.verify(state)) for c in goal.conditions))

    def describe(self) -> str:
        return _describe(self._require())

    def snapshot(self) -> tuple[Any, ...]:
        return (self._require().snapshot(), self._last_step)

    def restore(self, snap: tuple[Any, ...]) -> None:
        state_snap, self._last_step = snap
        self._require().restore(state_snap)

    # ------------------------------------------------------------------ extras
    @property
    def state(self) -> WorldState:
        """The true world state (for privileged policies and the oracle judge; never shown to planners)."""
        return self._require()

    @property
    def goal(self) -> Goal:
        return self._require_goal()

    def layout_dict(self) -> dict[str, Any]:
        """The current state as a layout dict (save it to pin this exact world later)."""
        return world_to_dict(self._require())

    def observe(self) -> Observation:
        """The observation of the current state (after a restore, for instance); ``feedback`` is ""."""
        return self._observe()

    def _observe(self) -> Observation:
        state = self._require()
        ep = self.episode
        assert ep is not None
        text = _describe(state) if self.observation in ("text", "both") else None
        image = None
        if self.observation in ("image", "both"):
            from votabench.world.render import render_observation

            image = render_observation(state, self._last_step)
        return Observation(ep.instruction, "", state.layout.object_words, state.n_steps, text, image)

    def _require(self) -> WorldState:
        if self._state is None:
            from votabench.errors import VotabenchError

            raise VotabenchError("SymbolicBackend: call reset(episode, seed) before stepping")
        return self._state

    def _require_goal(self) -> Goal:
        self._require()
        assert self._goal is not None
        return self._goal


def _outcome(out: Outcome) -> StepOutcome:
    if out.success:
        return "success"
    if out.exception:
        return "invalid" if out.category == "invalid" else "raised"
    return "failed"


def _load_layout(layout: str | Path | dict[str, Any]) -> InitialWorld:
    import json

    from votabench.errors import DataIntegrityError

    if isinstance(layout, dict):
        return world_from_dict(layout)
    p = Path(layout)
    try:
        return world_from_dict(json.loads(p.read_text()))
    except FileNotFoundError:
        raise DataIntegrityError(f"layout file {p} does not exist") from None
    except json.JSONDecodeError as e:
        raise DataIntegrityError(f"layout file {p} is not JSON: {e}") from None
