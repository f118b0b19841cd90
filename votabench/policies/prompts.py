"""Planner and judge prompts, as plain text: the three modes of the reference planner, in our own words.

The structure and fields follow the reference planner (docs/models.md): one user message per step
holding the latest image and this text. Modes:

* ``zero-shot``: instructions, ``Main Goal``, ``Previous Step Details``, ``Action List``, ``Object List``,
  rules, and the ``Reasoning:`` / ``Action:`` / ``Object:`` answer format.
* ``icl``: the same with 5 worked example plans, made by the project's expert on train episodes.
* ``sft``: the short format of the paper's appendix (``### Goal``, ``### Previous Steps``, lists, format).

Templates are text files with placeholders, replaced by name (any other text, braces included, is kept):

``{goal}``      the episode's instruction
``{history}``   one line per earlier output: ``#Step {i}: {step} (this action {feedback})``
``{actions}``   the Action List as a Python list: ``['find', 'pick up', ...]``
``{objects}``   the scene's Object List as a Python list, e.g. ``['apple', 'bowl']``
``{examples}``  the worked example plans (used by the ``icl`` template)
``{step_number}``  the 1-based number of the step being planned
``{visible}``   the observation's text of what is visible (``--observation text|both``; not used by the
                built-in templates, which, like the reference, show the scene as an image only)

Pass ``template=PATH`` (``--policy-arg template=PATH``) to use another wording; ``mode`` still decides the
history line format and whether example plans are built. Judge templates use ``{goal}``, ``{history}``,
``{step}``, ``{result}``, ``{state}`` and ``{examples}``.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from votabench.errors import VotabenchError

if TYPE_CHECKING:
    from votabench.data.models import Episode
    from votabench.policies.base import AgentInput, HistoryItem

# The Action List of the prompt, in the reference's order.
ACTIONS: tuple[str, ...] = (
    "find",
    "pick up",
    "put down",
    "open",
    "close",
    "slice",
    "turn on",
    "turn off",
    "done",
)

Mode = Literal["zero-shot", "icl", "sft"]
MODES: tuple[Mode, ...] = ("zero-shot", "icl", "sft")
_MODE_ALIASES = {
    **dict.fromkeys(("zero-shot", "zero_shot", "zeroshot", "zs"), "zero-shot"),
    **dict.fromkeys(("icl", "few-shot", "5-shot"), "icl"),
    "sft": "sft",
}
_TEMPLATE_FILES = {"zero-shot": "zero_shot.txt", "icl": "icl.txt", "sft": "sft.txt", "judge": "judge.txt"}
PLANNER_PLACEHOLDERS = ("goal", "history", "actions", "objects", "examples", "step_number", "visible")
JUDGE_PLACEHOLDERS = ("goal", "history", "step", "result", "state", "examples")
NO_HISTORY = "(no steps yet)"
N_ICL_EXAMPLES = 5


class PromptError(VotabenchError, ValueError):
    """A prompt mode, template or example set that cannot be used."""


def normalize_mode(mode: str) -> Mode:
    m = _MODE_ALIASES.get(mode.strip().lower())
    if m is None:
        raise PromptError(f"unknown prompt mode {mode!r}; use one of {', '.join(MODES)}")
    return m  # type: ignore[return-value]


# ------------------------------------------------------------------------------------------ templates
def builtin_template(name: str) -> str:
    """The text of a shipped template: ``zero-shot``, ``icl``, ``sft`` or ``judge``."""
    key = name if name == "judge" else normalize_mode(name)
    return (
        # joinpath one part at a time: Traversable.joinpath takes several only from Python 3.11.
        resources.files("votabench.policies")
        .joinpath("templates")
        .joinpath(_TEMPLATE_FILES[key])
        .read_text("utf-8")
    )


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


@dataclass(frozen=True)
class ExamplePlan:
    """A worked example for the ICL prompt: a goal and its complete skill sequence (ending with done)."""

    goal: str
    steps: tuple[str, ...]
    episode_id: str = ""


def format_examples(examples: Sequence[ExamplePlan]) -> str:
    blocks = []
    for n, ex in enumerate(examples, 1):
        lines = [f"Example {n}", f"Goal: {ex.goal}", "Plan:"]
        lines += [f"{i}. {s}" for i, s in enumerate(ex.steps, 1)]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


@cache
def icl_examples(n: int = N_ICL_EXAMPLES, seed: int = 0) -> tuple[ExamplePlan, ...]:
    """``n`` example plans of different task types, planned by the expert on train episodes.

    Deterministic for a given ``seed`` (and simulator version): the task types are taken in the
    benchmark's column order starting at ``seed``; for each, the first train episode with a human-written
    goal (in a seed-dependent order) that the expert solves from the episode's seed-0 layout.
    """
    from votabench.backends.symbolic import SymbolicBackend
    from votabench.data import TASK_TYPES, load_episodes
    from votabench.expert import solve
    from votabench.policies.builtin import stable_seed

    train = load_episodes("train")
    by_type: dict[str, list[Episode]] = {}
    for e in train:
        by_type.setdefault(e.task_type, []).append(e)
    types = [TASK_TYPES[(seed + i) % len(TASK_TYPES)] for i in range(len(TASK_TYPES))]
    backend = SymbolicBackend()
    out: list[ExamplePlan] = []
    for i in range(n):
        tt = types[i % len(types)]
        # Human-written goals first: they are what the benchmark's episodes look like.
        candidates = sorted(
            by_type.get(tt, []),
            key=lambda e: (e.instruction_source != "human", stable_seed("icl", seed, e.id)),
        )
        used = {x.episode_id for x in out}
        for e in candidates[:50]:
            if e.id in used:
                continue
            backend.reset(e, seed=0)
            plan = solve(backend.state, e)
            if plan:
                out.append(ExamplePlan(goal=e.instruction, steps=(*plan, "done"), episode_id=e.id))
                break
    if len(out) < n:
        raise PromptError(f"the expert planned only {len(out)} of {n} ICL examples from the train split")
    return tuple(out)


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
) -> str:
    """The text prompt for the next step (the image, if any, goes in the same user message).

    ``template`` is a template's TEXT (see :func:`load_template`); default: the mode's built-in one.
    ``examples`` are the ICL plans; default: :func:`icl_examples` when the template uses ``{examples}``.
    """
    m = normalize_mode(mode)
    text = template if template is not None else builtin_template(m)
    values = {
        "goal": episode_instruction.strip(),
        "history": format_history(history, m),
        "actions": format_list(ACTIONS),
        "objects": format_list(object_words),
        "step_number": str(len(history) + 1),
        "visible": (visible or "").strip(),
    }
    if "{examples}" in text:
        values["examples"] = format_examples(examples if examples is not None else icl_examples())
    return fill(text, values)


class PromptBuilder:
    """A policy's prompt settings, resolved once: mode, template text and (for ICL) the example plans."""

    def __init__(self, mode: str = "icl", template: str | Path | None = None, icl_seed: int = 0) -> None:
        self.mode: Mode = normalize_mode(mode)
        self.template = load_template(template) if template is not None else builtin_template(self.mode)
        self.icl_seed = icl_seed
        self._examples: tuple[ExamplePlan, ...] | None = None
        self.hash = template_hash(self.template)

    @property
    def examples(self) -> tuple[ExamplePlan, ...]:
        if self._examples is None:
            self._examples = (
                icl_examples(N_ICL_EXAMPLES, self.icl_seed) if "{examples}" in self.template else ()
            )
        return self._examples

    def __call__(self, inp: AgentInput) -> str:
        return build_prompt(
            self.mode,
            inp.observation.instruction or inp.episode.instruction,
            inp.history,
            inp.observation.object_words,
            template=self.template,
            examples=self.examples,
            visible=inp.observation.visible_text,
        )

    def describe(self) -> dict[str, str]:
        """What to record in a run's metadata."""
        return {"prompt_mode": self.mode, "prompt_template_sha256": self.hash}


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
) -> str:
    """The goal-progress rating prompt (1-5) for one candidate step; the resulting image goes beside it."""
    text = template if template is not None else builtin_template("judge")
    values = {
        "goal": goal.strip(),
        "history": format_history(history, "zero-shot"),
        "step": step,
        "result": result,
        "state": state.strip() or "(shown in the image)",
        "examples": f"\n{examples.strip()}\n" if examples.strip() else "",
    }
    return fill(text, values)
