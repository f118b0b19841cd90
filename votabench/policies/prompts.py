"""Planner and judge prompts, as plain text: the three modes of the reference planner, in our own words.

The structure and fields follow the reference planner (docs/models.md): one user message per step
holding the latest image and this text. Modes:

* ``zero-shot``: instructions, ``Main Goal``, ``Previous Step Details``, ``Action List``, ``Object List``,
  rules, and the ``Reasoning:`` / ``Action:`` / ``Object:`` answer format.
* ``icl``: the same with 5 worked example plans, made by the project's expert on train episodes when the
  data is built (:func:`votabench.data.load_icl_examples`; this module only formats them).
* ``sft``: the short format of the paper's appendix (``### Goal``, ``### Previous Steps``, lists, format).

Each mode has two built-in wordings, one per *world*: ``image`` (the scene is the image, as the
reference shows it) and ``text`` (the observation text stands where a VLM sees the image). A builder
with no explicit template picks the world per input: ``text`` whenever the observation carries text
(``--observation text`` or ``both``), ``image`` otherwise, and records which in ``prompt_template``.
The text-world ``sft`` template is compact on purpose (goal, the last :data:`RECENT_STEPS` outputs, the
observation, and an ``Action:`` / ``Object:`` answer without a reasoning line): it is the format of the
small models trained from scratch on collected rows (docs/method.md), where every token costs compute.

Templates are text files with placeholders, replaced by name (any other text, braces included, is kept):

``{goal}``      the episode's instruction
``{history}``   one line per earlier output: ``#Step {i}: {step} (this action {feedback})``
``{actions}``   the Action List as a Python list: ``['find', 'pick up', ...]``
``{objects}``   the scene's Object List as a Python list, e.g. ``['apple', 'bowl']``
``{examples}``  the worked example plans (used by the ``icl`` template)
``{step_number}``  the 1-based number of the step being planned
``{visible}``   the observation's text of what is visible (``--observation text|both``; used by the
                text-world built-in templates, where the image-world ones show the scene as an image)
``{object_names}``  the Object List as plain words, ``apple, bowl, butter knife`` (fewer tokens than
                ``{objects}``; for user templates)
``{recent}``    the last :data:`RECENT_STEPS` outputs, one per line: ``#{i} {step}: {feedback}``
                (``none`` before the first step; used by the compact text-world ``sft`` template)

Pass ``template=PATH`` (``--policy-arg template=PATH``) to use another wording; ``mode`` still decides the
history line format and whether the example plans are filled in. Judge templates use ``{goal}``,
``{history}``, ``{step}``, ``{result}``, ``{state}`` and ``{examples}``.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping, Sequence
from functools import cache
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from votabench.errors import VotabenchError
from votabench.vocab import ACTION_LIST, DEFAULT_PROMPT_MODE, PROMPT_MODES, PromptMode

if TYPE_CHECKING:
    from votabench.data.models import ExamplePlan
    from votabench.policies.base import AgentInput, HistoryItem

ACTIONS = ACTION_LIST  # the prompt's Action List, in the reference planner's order (votabench.vocab)

Mode = PromptMode
World = Literal["image", "text"]
WORLDS: tuple[World, ...] = ("image", "text")
MODES: tuple[Mode, ...] = PROMPT_MODES
_MODE_ALIASES = {
    **dict.fromkeys(("zero-shot", "zero_shot", "zeroshot", "zs"), "zero-shot"),
    **dict.fromkeys(("icl", "few-shot", "5-shot"), "icl"),
    "sft": "sft",
}
_TEMPLATE_FILES = {"zero-shot": "zero_shot", "icl": "icl", "sft": "sft", "judge": "judge", "state": "state"}
PLANNER_PLACEHOLDERS = (
    "goal", "history", "actions", "objects", "examples", "step_number", "visible", "recent", "object_names",
)  # fmt: skip
JUDGE_PLACEHOLDERS = ("goal", "history", "step", "result", "state", "examples")
STATE_PLACEHOLDERS = ("state", "step")
NO_HISTORY = "(no steps yet)"
RECENT_STEPS = 4  # outputs shown by ``{recent}``: the text-world state says the rest (what is held, where)


class PromptError(VotabenchError, ValueError):
    """A prompt mode, template or example set that cannot be used."""


def normalize_mode(mode: str) -> Mode:
    m = _MODE_ALIASES.get(mode.strip().lower())
    if m is None:
        raise PromptError(f"unknown prompt mode {mode!r}; use one of {', '.join(MODES)}")
    return m  # type: ignore[return-value]


# ------------------------------------------------------------------------------------------ templates
def check_world(world: str) -> World:
    if world not in WORLDS:
        raise PromptError(f"unknown prompt world {world!r}; use one of {', '.join(WORLDS)}")
    return world


def template_name(name: str, world: str = "image") -> str:
    """The name a built-in template is recorded under: ``sft`` (image world), ``sft-text`` (text world)."""
    key = name if name in ("judge", "state") else normalize_mode(name)
    return key if check_world(world) == "image" else f"{key}-text"


@cache
def builtin_template(name: str, world: str = "image") -> str:
    """The text of a shipped template: ``zero-shot``, ``icl``, ``sft``, ``judge`` or ``state`` (the
    collector's state-prediction prompt), in the ``image`` or the ``text`` world."""
    key = name if name in ("judge", "state") else normalize_mode(name)
    file = _TEMPLATE_FILES[key] + ("_text" if check_world(world) == "text" else "") + ".txt"
    # joinpath one part at a time: Traversable.joinpath takes several only from Python 3.11.
    return resources.files("votabench.policies").joinpath("templates").joinpath(file).read_text("utf-8")


def load_template(template: str | Path, placeholders: Sequence[str] = PLANNER_PLACEHOLDERS) -> str:
    """A template's text from a built-in name or a file path; checked for at least ``{goal}``."""
    text: str
    if isinstance(template, str) and (template == "judge" or template.strip().lower() in _MODE_ALIASES):
        text = builtin_template(template)
    else:
        path = Path(template).expanduser()
        if not path.is_file():
            raise PromptError(f"prompt template {str(template)!r} is neither a built-in name nor a file")
        try:
            text = path.read_text("utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise PromptError(f"cannot read prompt template {path}: {e}") from e
    if "{goal}" not in text:
        found = ", ".join(sorted(used_placeholders(text, placeholders))) or "none"
        raise PromptError(f"prompt template {str(template)!r} has no {{goal}} placeholder; it has: {found}")
    return text


def used_placeholders(text: str, placeholders: Sequence[str] = PLANNER_PLACEHOLDERS) -> set[str]:
    return {p for p in placeholders if "{" + p + "}" in text}


def fill(template: str, values: Mapping[str, str]) -> str:
    """Replace ``{name}`` for the given names only, in one pass (values are never re-scanned)."""
    if not values:
        return template
    pattern = re.compile("|".join(re.escape("{" + k + "}") for k in values))
    return pattern.sub(lambda m: values[m.group(0)[1:-1]], template)


def template_hash(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# ------------------------------------------------------------------------------------------ fields
def format_list(words: Sequence[str]) -> str:
    """A list as the reference prints it (Python repr): ``['apple', 'bowl']``."""
    return repr(list(words))


def format_history(history: Sequence[HistoryItem], mode: str = "zero-shot", empty: str | None = None) -> str:
    """``#Step {i+1}: {step} (this action {feedback})`` per earlier output, one per line.

    The reference's SFT prompt leaves the parenthesis open; we reproduce that, since an SFT model is
    trained and evaluated on the same lines.
    """
    m = normalize_mode(mode)
    close = "" if m == "sft" else ")"
    lines = [f"#Step {i + 1}: {h.step} (this action {h.feedback}{close}" for i, h in enumerate(history)]
    if not lines:
        return (NO_HISTORY if m != "sft" else "") if empty is None else empty
    return "\n".join(lines)


def format_recent(history: Sequence[HistoryItem], n: int = RECENT_STEPS) -> str:
    """The last ``n`` outputs, ``#{i} {step}: {feedback}`` per line (``i`` counts from the episode start)."""
    start = max(0, len(history) - n)
    lines = [f"#{i + 1} {h.step}: {h.feedback.strip()}" for i, h in enumerate(history[start:], start)]
    return "\n".join(lines) if lines else "none"


def format_examples(examples: Sequence[ExamplePlan]) -> str:
    blocks = []
    for n, ex in enumerate(examples, 1):
        lines = [f"Example {n}", f"Goal: {ex.goal}", "Plan:"]
        lines += [f"{i}. {s}" for i, s in enumerate(ex.steps, 1)]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def _built_examples() -> tuple[ExamplePlan, ...]:
    from votabench.data import load_icl_examples  # lazy: only an ICL prompt reads the built data

    return load_icl_examples()


# ------------------------------------------------------------------------------------------ planner
def build_prompt(
    mode: str,
    episode_instruction: str,
    history: Sequence[HistoryItem],
    object_words: Sequence[str],
    *,
    template: str | None = None,
    examples: Sequence[ExamplePlan] | None = None,
    visible: str | None = None,
    world: str | None = None,
) -> str:
    """The text prompt for the next step (the image, if any, goes in the same user message).

    ``template`` is a template's TEXT (see :func:`load_template`); default: the mode's built-in one of
    ``world``, which defaults to ``text`` when ``visible`` is given and ``image`` otherwise.
    ``examples`` are the ICL plans; default: the built ones (:func:`votabench.data.load_icl_examples`)
    when the template uses ``{examples}``.
    """
    m = normalize_mode(mode)
    if template is None:
        template = builtin_template(m, world or ("text" if visible is not None else "image"))
    text = template
    values = {
        "goal": episode_instruction.strip(),
        "history": format_history(history, m),
        "recent": format_recent(history),
        "actions": format_list(ACTIONS),
        "objects": format_list(object_words),
        "object_names": ", ".join(object_words),
        "step_number": str(len(history) + 1),
        "visible": (visible or "").strip(),
    }
    if "{examples}" in text:
        values["examples"] = format_examples(examples if examples is not None else _built_examples())
    return fill(text, values)


class PromptBuilder:
    """A policy's prompt settings, resolved once: mode, template text and (for ICL) the example plans.

    With no ``template``, the world is ``world`` if given, else chosen per input: ``text`` when the
    observation has text (``--observation text|both``), ``image`` otherwise. ``describe()`` reports the
    template of the latest call (a run's inputs all come from one observation mode).
    """

    def __init__(
        self,
        mode: str = DEFAULT_PROMPT_MODE,
        template: str | Path | None = None,
        world: str | None = None,
    ) -> None:
        self.mode: Mode = normalize_mode(mode)
        self.world: World | None = None if world is None else check_world(world)
        self.custom = template is not None
        self.template = (
            load_template(template) if template is not None else builtin_template(self.mode, world or "image")
        )
        self._examples: tuple[ExamplePlan, ...] | None = None
        self.hash = template_hash(self.template)
        self.template_name = "custom" if self.custom else template_name(self.mode, world or "image")
        self._last: tuple[str, str] = (self.template_name, self.hash)

    def template_for(self, inp: AgentInput) -> tuple[str, str]:
        """(name, text) of the template that ``inp`` gets."""
        if self.custom:
            return self.template_name, self.template
        world = self.world or ("text" if inp.observation.visible_text is not None else "image")
        return template_name(self.mode, world), builtin_template(self.mode, world)

    @property
    def examples(self) -> tuple[ExamplePlan, ...]:
        if self._examples is None:
            uses = "{examples}" in self.template or (
                not self.custom and "{examples}" in builtin_template(self.mode, "text")
            )
            self._examples = _built_examples() if uses else ()
        return self._examples

    def __call__(self, inp: AgentInput) -> str:
        name, text = self.template_for(inp)
        self._last = (name, self.hash if self.custom else template_hash(text))
        return build_prompt(
            self.mode,
            inp.observation.instruction or inp.episode.instruction,
            inp.history,
            inp.observation.object_words,
            template=text,
            examples=self.examples if "{examples}" in text else (),
            visible=inp.observation.visible_text,
        )

    def describe(self) -> dict[str, str]:
        """What to record in a run's metadata: the mode, and the name and hash of the template last used."""
        name, sha = self._last
        return {"prompt_mode": self.mode, "prompt_template": name, "prompt_template_sha256": sha}


# ------------------------------------------------------------------------------------------ retries
def remap_prompt(action: str, obj: str, object_words: Sequence[str]) -> str:
    """Asks the model to map an answer whose action or object is not in the lists onto valid ones."""
    return (
        f"The step you proposed, action '{action}' with object '{obj}', cannot be carried out: the action "
        f"must be one of {format_list(ACTIONS)} and the object one of {format_list(object_words)}, written "
        "exactly as listed. Pick the action and the object from these lists that are closest to what you "
        "meant, and answer in exactly this format:\nAction: <one action>\nObject: <one object>"
    )


def regen_prompt(previous_answer: str, object_words: Sequence[str]) -> str:
    """Asks the model to restate an answer that lacked an action or an object."""
    return (
        "Your answer below does not name both an action and an object.\n\n"
        f"--- answer ---\n{previous_answer}\n--- end ---\n\n"
        f"Restate the step you meant, with one action from {format_list(ACTIONS)} and one object from "
        f"{format_list(object_words)}, in exactly this format:\n"
        "Reasoning: <one sentence>\nAction: <one action>\nObject: <one object>"
    )


# ------------------------------------------------------------------------------------------ judge
def build_judge_prompt(
    goal: str,
    history: Sequence[HistoryItem],
    step: str,
    result: str,
    state: str,
    *,
    template: str | None = None,
    examples: str = "",
    world: str = "image",
) -> str:
    """The goal-progress rating prompt (1-5) for one candidate step; the resulting image goes beside it.

    ``world="text"`` picks the built-in wording for a judge that reads the state text instead of an image.
    """
    text = template if template is not None else builtin_template("judge", world)
    values = {
        "goal": goal.strip(),
        "history": format_history(history, "zero-shot"),
        "step": step,
        "result": result,
        "state": state.strip() or "(shown in the image)",
        "examples": f"\n{examples.strip()}\n" if examples.strip() else "",
    }
    return fill(text, values)


# ------------------------------------------------------------------------------------------ state
def build_state_prompt(step: str, state: str | None = None, *, template: str | None = None) -> str:
    """The collector's state-prediction prompt: the step to take and, in the text world, the current
    state's text (``state``); in the image world the image of the state goes beside it instead."""
    world = "text" if state is not None else "image"
    text = template if template is not None else builtin_template("state", world)
    return fill(text, {"step": step, "state": (state or "").strip()})


def wants_reasoning(template: str) -> bool:
    """Whether a planner template asks for a ``Reasoning:`` line (training answers then carry one)."""
    return "Reasoning:" in template
