"""The planner's answer format, in one place: what ends an episode, how a step text splits into skill and
object, and how a ``Reasoning:`` / ``Action:`` / ``Object:`` answer is read (:func:`parse`) and written
(:func:`format`). The evaluator, the collector and the trainer's rows all go through these functions, so
collected data is written in the format that evaluation reads.

A leaf of the core: it imports nothing of votabench but :mod:`votabench.vocab`.

Rules of the reference planner and evaluator that we keep (docs/models.md, docs/semantics.md):

* ``done`` anywhere in a step ends the episode (:func:`is_done`): ``"done apple"`` and ``"undone"`` too.
* A step is dispatched on its prefix (:func:`split_step`): the first skill that it starts with, followed
  by a space, exactly as written (no stripping, no case folding).
* ``Action:`` / ``Object:`` values are the first match of ``Action:\\s*(?:\\[(.*?)\\]|(.*?))(?=\\n|$)``
  (a bracketed value wins; ``\\s*`` may cross a newline, so an empty ``Action:`` line takes the next line).
* ``done`` in the action, checked BEFORE lowercasing, gives ``"done"`` whatever the object (so ``Done``
  is not caught there). Then action and object are lowercased (except the object ``CD``); a valid pair is
  ``"{action} {object}"``. ``Action: Done`` / ``Object: apple`` thus gives ``"done apple"``, which still
  ends the episode.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

from votabench.vocab import ACTION_LIST, DONE, SKILLS

_ACTION_RE = re.compile(r"Action:\s*(?:\[(.*?)\]|(.*?))(?=\n|$)")
_OBJECT_RE = re.compile(r"Object:\s*(?:\[(.*?)\]|(.*?))(?=\n|$)")
_REASONING_RE = re.compile(r"Reasoning:\s*(.*?)(?=\n\s*Action:|\Z)", re.S)
_VALID_ACTIONS = frozenset(ACTION_LIST)
NO_OBJECT = "none"  # the Object an answer writes for a step without one (``done``)

Retry = Literal["remap", "regen"]


# ------------------------------------------------------------------------------------------ steps
def is_done(step: str) -> bool:
    """Whether ``step`` ends the episode: the reference's substring rule (``alfred_evaluator_former.py``)."""
    return DONE in step


def split_step(step: str, skills: Sequence[str] = SKILLS) -> tuple[str, str] | None:
    """``"pick up the apple"`` -> ``("pick up", "the apple")``: the first of ``skills`` that ``step``
    starts with, followed by a space, and the text after that space; None when it starts with none.

    This is the reference evaluator's prefix dispatch, on the text exactly as written: ``" find apple"``
    and ``"Find apple"`` start with no skill. No skill word is a prefix of another's ``"{skill} "``, so
    the order of ``skills`` never changes the answer.
    """
    for skill in skills:
        if step.startswith(skill + " "):
            return skill, step[len(skill) + 1 :]
    return None


def action_object(step: str) -> tuple[str, str]:
    """The ``Action`` and ``Object`` values that an answer for ``step`` writes.

    ``"pick up apple"`` -> ``("pick up", "apple")``; a step that ends the episode -> ``("done", "none")``;
    a step naming no skill is split at its first space (``"dance apple"`` -> ``("dance", "apple")``).
    """
    s = step.strip()
    if is_done(s):
        return DONE, NO_OBJECT
    hit = split_step(s)
    if hit is not None:
        return hit[0], hit[1].strip()
    head, _, rest = s.partition(" ")
    return head, rest or NO_OBJECT


# ------------------------------------------------------------------------------------------ writing
def format(step: str, reasoning: str | None = None) -> str:
    """The answer for ``step``: ``Reasoning:`` (left out when ``reasoning`` is None), ``Action:`` and
    ``Object:`` lines.

    :func:`parse` reads it back to ``step`` for every step of a skill and a listed object (and to
    ``"done"`` for a step that ends the episode), given a reasoning on one line that names no
    ``Action:`` or ``Object:`` field (the parser takes the first of each); and the reasoning too, unless
    it is blank (the reference's pattern then runs on over the field lines).
    """
    action, obj = action_object(step)
    fields = f"Action: {action}\nObject: {obj}"
    return fields if reasoning is None else f"Reasoning: {reasoning}\n{fields}"


# ------------------------------------------------------------------------------------------ reading
@dataclass(frozen=True)
class ParsedAnswer:
    """One parsed planner answer."""

    step: str  # the skill text for the session, "done", or "" when the answer is unusable
    action: str | None = None  # the extracted values, as written (None when the field is absent)
    object: str | None = None
    reasoning: str | None = None
    retry: Retry | None = None  # the follow-up the reference sends when the answer is unusable
    error: str | None = None  # why the answer is unusable (None when ``step`` is usable)
    reference_crash: bool = False  # the reference's parser raises on this answer (reference_parser_crashes)

    @property
    def ok(self) -> bool:
        return self.error is None


def _field(pattern: re.Pattern[str], text: str) -> str | None:
    m = pattern.search(text)
    if m is None:
        return None
    value = m.group(1) if m.group(1) is not None else m.group(2)
    return (value or "").strip()


def reasoning_of(text: str | None) -> str | None:
    """The ``Reasoning:`` value of an answer (up to the ``Action:`` line), stripped; None without one."""
    if not isinstance(text, str):
        return None
    m = _REASONING_RE.search(text)
    return m.group(1).strip() if m else None


def reference_parser_crashes(text: str | None) -> bool:
    """Whether the reference's parser raises on this answer, dropping the whole episode (docs/semantics.md).

    It reads a field as ``(m.group(1) or m.group(2)).strip()``: an empty bracketed value (``Action: []``
    or ``Object: []``, the first match of the field) has group 1 ``""`` and group 2 None, so ``.strip()``
    raises; a null answer (no content at all) fails in ``re.search``. The planner call is outside the
    evaluator's ``try``, so the episode leaves its results. We treat such a value as missing (a regen
    follow-up), or end the episode as the reference does under ``Rules.empty_brackets="drop"``.
    """
    if not isinstance(text, str):
        return True
    for pattern in (_ACTION_RE, _OBJECT_RE):
        m = pattern.search(text)
        if m is not None and m.group(1) == "":
            return True
    return False


def is_complete(text: str) -> bool:
    """Whether more text could not change the ``Action`` and ``Object`` that :func:`parse` reads from
    ``text``: both first matches exist and are followed by more text (a value runs to its line's end).
    A generator may stop there and get exactly the step that generating on would give."""
    for pattern in (_ACTION_RE, _OBJECT_RE):
        m = pattern.search(text)
        if m is None or m.end() >= len(text):  # absent, or the value may still grow (it ends at the end)
            return False
    return True


def parse(text: str | None, object_words: Sequence[str]) -> ParsedAnswer:
    """Read ``Reasoning:`` / ``Action:`` / ``Object:`` from a planner answer and validate the values
    against the Action List and ``object_words``. Pure, and never raises: any text gives an answer whose
    ``step`` is the skill text to execute or ``""`` with an ``error`` saying why."""
    p = _parse(text, object_words)
    if reference_parser_crashes(text):
        return replace(p, reference_crash=True)
    return p


def _parse(text: str | None, object_words: Sequence[str]) -> ParsedAnswer:
    if not isinstance(text, str):
        return ParsedAnswer(step="", retry="regen", error="empty response")
    action, obj = _field(_ACTION_RE, text), _field(_OBJECT_RE, text)
    base: dict[str, Any] = {"action": action, "object": obj, "reasoning": reasoning_of(text)}
    if not action or not obj:
        missing = [name for name, v in (("Action", action), ("Object", obj)) if not v]
        what = " and ".join(missing)
        return ParsedAnswer(step="", retry="regen", error=f"no {what} in the response", **base)
    if is_done(action):  # before lowercasing, as the reference does
        return ParsedAnswer(step=DONE, **base)
    act = action.lower()
    o = obj if obj == "CD" else obj.lower()
    problems = []
    if act not in _VALID_ACTIONS:
        problems.append(f"action {act!r} is not in the Action List")
    if o not in object_words:
        problems.append(f"object {o!r} is not in the Object List")
    if problems:
        return ParsedAnswer(step="", retry="remap", error="; ".join(problems), **base)
    return ParsedAnswer(step=f"{act} {o}", **base)


__all__ = [
    "NO_OBJECT",
    "ParsedAnswer",
    "Retry",
    "action_object",
    "format",
    "is_complete",
    "is_done",
    "parse",
    "reasoning_of",
    "reference_parser_crashes",
    "split_step",
]
