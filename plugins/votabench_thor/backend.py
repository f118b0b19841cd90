"""``AI2ThorBackend``: the Backend protocol on AI2-THOR 2.1.0, registered as ``ai2thor``.

Per episode (§B.1): reset to ``FloorPlan<n>``, take the Object List from that reset event, restore the
trial's scene from ALFRED's traj_data (object poses, toggles, dirty-and-empty), precompute the reachable
positions, run the trial's ``init_action``. Steps run the reference's skills
(:mod:`votabench_thor.skills`); goals are the core's goal algebra over THOR metadata
(:mod:`votabench_thor.goals`), the same definition the symbolic backend checks.

Like the symbolic backend, ``step`` executes one skill text and never raises on bad text; the session
(:class:`votabench.loop.session.EpisodeSession`) detects ``done``, applies the 25-output limit and the stale
feedback after an exception, and builds the feedback string. ``StepResult`` is the core's typed contract
(:mod:`votabench.backends.base`); a failure that AI2-THOR decided has category ``simulator`` and THOR's
``errorMessage`` in ``reason``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from votabench.backends.base import GoalReport, Observation, StepOutcome, StepResult
from votabench.vocab import OBSERVATION_MODES
from votabench.world.facts import prompt_object_words
from votabench.world.rules import Rules
from votabench_thor.controller import ControllerFactory, ThorSession, thor_controller_factory
from votabench_thor.goals import goal_report
from votabench_thor.skills import ThorSkills
from votabench_thor.traj import load_traj_data

if TYPE_CHECKING:
    from votabench.data.models import Episode


class AI2ThorBackend:
    """The Backend protocol on AI2-THOR 2.1.0 (see docs/thor.md: not yet run against a live simulator).

    ``controller_factory`` returns a started controller (``reset``, ``step``, ``last_event``, ``stop``);
    the default starts ``ai2thor``'s on ``x_display`` at the first ``reset``. ``rules``: THOR itself
    decides what most symbolic rule flags approximate; ``drop_fallback`` and ``slice_requires_knife``
    are evaluator rules and apply here too. ``snapshot()``/``restore()`` are not cheap: a snapshot is
    the step list, and restore replays it from the episode start (THOR has no state copy), so the
    tree-search collector should use the symbolic backend.
    """

    name = "ai2thor"

    def __init__(
        self,
        alfred_data: str | Path | None = None,
        x_display: str | None = None,
        quality: str = "MediumCloseFitShadows",
        observation: str = "image",
        rules: str | Rules | dict[str, Any] | None = "reference",
        controller_factory: ControllerFactory | None = None,
    ) -> None:
        if observation not in OBSERVATION_MODES:
            raise ValueError(f"observation={observation!r}: choose one of {', '.join(OBSERVATION_MODES)}")
        self.rules = Rules.resolve(rules)
        self.alfred_data = Path(alfred_data).expanduser() if alfred_data else None
        self.observation_mode = observation
        self.session = ThorSession(controller_factory or thor_controller_factory(x_display, quality))
        self.skills = ThorSkills(self.session, self.rules)
        self.episode: Episode | None = None
        self._seed = 0
        self._words: tuple[str, ...] = ()
        self._steps = 0
        self._history: list[str] = []

    # ------------------------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        self.session.close()

    def reset(self, episode: Episode, seed: int = 0) -> Observation:
        traj = load_traj_data(episode, self.alfred_data)  # fail before starting Unity when data is missing
        reset_md = self.session.reset_scene(episode.scene)
        # Object names ("Apple_3c8e...") rather than types, as the reference (§B.2); sorted words.
        self._words = prompt_object_words([str(o["name"]).split("_")[0] for o in reset_md["objects"]])
        self.session.restore_scene(traj["scene"])
        self.skills.reset()
        self.episode, self._seed, self._steps, self._history = episode, seed, 0, []
        return self._observation("")

    # ------------------------------------------------------------------------------------- protocol
    def step(self, skill_text: str) -> StepResult:
        self._require()
        self._steps += 1
        self._history.append(skill_text)
        out = self.skills.execute(skill_text)
        outcome: StepOutcome = (
            "success"
            if out.success
            else ("invalid" if out.category == "invalid" else "raised")
            if out.exception
            else "failed"
        )
        return StepResult(
            outcome=outcome,
            message=out.message,
            observation=self._observation(""),  # the session sets the feedback
            reason=out.reason,
            category=out.category,  # type: ignore[arg-type]  # skills' categories are base.Category
            skill=out.skill,
            target=out.target,
            dropped=out.dropped,
            put_fallback=out.put_fallback,
        )

    def goal_satisfied(self) -> bool:
        return self.goal_report().satisfied

    def goal_report(self) -> GoalReport:
        """The goal conditions on the current THOR state."""
        return goal_report(self._require(), self.session.metadata, self.session.marks.as_dict())

    def describe(self) -> str:
        self._require()
        md = self.session.metadata
        held = [str(o["objectType"]) for o in md.get("inventoryObjects") or ()]
        visible = sorted({str(o["objectType"]) for o in md["objects"] if o.get("visible")})
        return f"Holding: {', '.join(held) or 'nothing'}. Visible: {', '.join(visible) or 'nothing'}."

    def snapshot(self) -> tuple[Any, ...]:
        return (self._require(), self._seed, tuple(self._history))

    def restore(self, snap: tuple[Any, ...]) -> None:
        episode, seed, steps = snap
        self.reset(episode, seed)
        for s in steps:
            self.step(s)

    # --------------------------------------------------------------------------------------- helpers
    def _require(self) -> Episode:
        if self.episode is None:
            raise RuntimeError("AI2ThorBackend used before reset(episode): reset it first")
        return self.episode

    def _observation(self, feedback: str) -> Observation:
        episode = self._require()
        image = None
        if self.observation_mode in ("image", "both"):
            frame = self.session.frame()
            if frame is not None:
                from PIL import Image

                image = Image.fromarray(frame)
        text = self.describe() if self.observation_mode in ("text", "both") else None
        return Observation(episode.instruction, feedback, self._words, self._steps, text, image)
