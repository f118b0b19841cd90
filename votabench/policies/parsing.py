"""Planner response parsing, as the reference planner does it (docs/models.md), plus its retries.

``parse_response`` is pure and never raises: any text gives a :class:`ParsedStep` whose ``step`` is the
skill text to execute (``"pick up apple"``, ``"done"``) or ``""`` with an ``error`` saying why, and whose
``retry`` says which follow-up the reference would send to the model (``remap`` when both values are
there but not in the lists, ``regen`` when one is missing). :class:`RetryFlow` runs those follow-ups:
the policy asks the same model, feeds the answer back, and records every exchange in the output's
``meta``; retries are not steps.

Rules of the reference that we keep:

* ``Action:`` / ``Object:`` values are the first match of ``Action:\\s*(?:\\[(.*?)\\]|(.*?))(?=\\n|$)``
  (a bracketed value wins; ``\\s*`` may cross a newline, so an empty ``Action:`` line takes the next line).
* ``done`` in the action, checked BEFORE lowercasing, gives ``"done"`` whatever the object (so ``Done``
  is not caught there). Then action and object are lowercased (except the object ``CD``); a valid pair is
  ``"{action} {object}"``. ``Action: Done`` / ``Object: apple`` thus gives ``"done apple"``, which still
  ends the episode (the session's substring rule).
* The reference makes 3 parse attempts; the answer to its third follow-up is never parsed, so we do not
  send it: ``retries=2`` is the reference's flow, ``retries=0`` parses the first answer only.
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from votabench.policies.prompts import ACTIONS, regen_prompt, remap_prompt

_ACTION_RE = re.compile(r"Action:\s*(?:\[(.*?)\]|(.*?))(?=\n|$)")
_OBJECT_RE = re.compile(r"Object:\s*(?:\[(.*?)\]|(.*?))(?=\n|$)")
_REASONING_RE = re.compile(r"Reasoning:\s*(.*?)(?=\n\s*Action:|\Z)", re.S)
_VALID_ACTIONS = frozenset(ACTIONS)

Retry = Literal["remap", "regen"]
REFERENCE_RETRIES = 2


@dataclass(frozen=True)
class ParsedStep:
    """One parsed planner answer."""

    step: str  # the skill text for the session, "done", or "" when the answer is unusable
    action: str | None = None  # the extracted values, as written (None when the field is absent)
    object: str | None = None
    reasoning: str | None = None
    retry: Retry | None = None  # the follow-up the reference sends when the answer is unusable
    error: str | None = None  # why the answer is unusable (None when ``step`` is usable)
    reference_crash: bool = (
        False  # the reference's parser raises on this answer (see reference_parser_crashes)
    )

    @property
    def ok(self) -> bool:
        return self.error is None


def _field(pattern: re.Pattern[str], text: str) -> str | None:
    m = pattern.search(text)
    if m is None:
        return None
    value = m.group(1) if m.group(1) is not None else m.group(2)
    return (value or "").strip()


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


def parse_response(text: str | None, object_words: Sequence[str]) -> ParsedStep:
    """Parse ``Reasoning:`` / ``Action:`` / ``Object:`` from a planner answer; validate against the lists."""
    p = _parse_response(text, object_words)
    if reference_parser_crashes(text):
        return replace(p, reference_crash=True)
    return p


def _parse_response(text: str | None, object_words: Sequence[str]) -> ParsedStep:
    if not isinstance(text, str):
        return ParsedStep(step="", retry="regen", error="empty response")
    action, obj = _field(_ACTION_RE, text), _field(_OBJECT_RE, text)
    m = _REASONING_RE.search(text)
    reasoning = m.group(1).strip() if m else None
    base: dict[str, Any] = {"action": action, "object": obj, "reasoning": reasoning}
    if not action or not obj:
        missing = [name for name, v in (("Action", action), ("Object", obj)) if not v]
        what = " and ".join(missing)
        return ParsedStep(step="", retry="regen", error=f"no {what} in the response", **base)
    if "done" in action:  # before lowercasing, as the reference does
        return ParsedStep(step="done", **base)
    act = action.lower()
    o = obj if obj == "CD" else obj.lower()
    problems = []
    if act not in _VALID_ACTIONS:
        problems.append(f"action {act!r} is not in the Action List")
    if o not in object_words:
        problems.append(f"object {o!r} is not in the Object List")
    if problems:
        return ParsedStep(step="", retry="remap", error="; ".join(problems), **base)
    return ParsedStep(step=f"{act} {o}", **base)


@dataclass
class RetryFlow:
    """The reference's follow-up loop for one answer, driven by the policy.

    >>> flow = RetryFlow("Action: grab\\nObject: apple", ["apple"], retries=2)
    >>> flow.pending is not None  # the policy sends flow.pending to the model ...
    True
    >>> flow.feed("Action: pick up\\nObject: apple")  # ... and feeds back its answer
    >>> flow.parsed.step, len(flow.exchanges)
    ('pick up apple', 1)
    """

    text: str | None
    object_words: Sequence[str]
    retries: int = REFERENCE_RETRIES
    parsed: ParsedStep = field(init=False)
    exchanges: list[dict[str, Any]] = field(init=False, default_factory=list)
    pending: str | None = field(init=False, default=None)  # the follow-up prompt to send, if any

    reference_crash: bool = field(init=False, default=False)  # the reference's parser raised on an answer

    def __post_init__(self) -> None:
        self.parsed = parse_response(self.text, self.object_words)
        self.reference_crash = self.parsed.reference_crash
        self._plan_next(self.text)

    def _plan_next(self, last_text: str | None) -> None:
        p = self.parsed
        if p.ok or len(self.exchanges) >= self.retries:
            self.pending = None
        elif p.retry == "remap":
            self.pending = remap_prompt(p.action or "", p.object or "", self.object_words)
        else:
            self.pending = regen_prompt(last_text or "", self.object_words)

    def feed(self, answer: str | None, error: str | None = None) -> None:
        """The model's answer to ``pending`` (or the error that prevented one)."""
        if self.pending is None:
            raise RuntimeError("RetryFlow.feed() with no pending follow-up")
        kind = self.parsed.retry
        prompt = clip_text(self.pending)  # a regen prompt quotes the whole answer, which is recorded already
        if error is not None:
            self.exchanges.append({"kind": kind, "prompt": prompt, "error": error})
            self.pending = None  # a transport failure ends the flow; the first parse's verdict stands
            return
        self.parsed = parse_response(answer, self.object_words)
        self.reference_crash = self.reference_crash or self.parsed.reference_crash
        self.exchanges.append(
            {
                "kind": kind,
                "prompt": prompt,
                "raw": answer,
                "step": self.parsed.step,
                "error": self.parsed.error,
            }
        )
        self._plan_next(answer)

    def meta(self) -> dict[str, Any]:
        """What a policy records: the parsed fields and every follow-up exchange."""
        p = self.parsed
        out: dict[str, Any] = {"action": p.action, "object": p.object, "reasoning": p.reasoning}
        if self.exchanges:
            out["retries"] = list(self.exchanges)
        if self.reference_crash:
            out["reference_parser_crash"] = True
        return out


RECORDED_PROMPT_CHARS = 2000


def clip_text(text: str, limit: int = RECORDED_PROMPT_CHARS) -> str:
    """``text`` as recorded: at most ``limit`` characters, then how many were left out."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... [{len(text) - limit} more characters not recorded]"


# ------------------------------------------------------------------------------------------ judge
_SCORE_LINE = re.compile(r"Goal Progress Score\W*\[(\d+)\]", re.I)
_BRACKETED_INT = re.compile(r"\[(\d+)\]")
_INT = re.compile(r"\d+")


def extract_score(text: str | None) -> float | None:
    """A judge's goal-progress score, as the reference extracts it (docs/collect.md).

    The first ``[n]``, else the mean of all integers, else None. One refinement: an ``[n]`` right after
    ``Goal Progress Score`` wins, so an answer that first quotes the scale (``[1] ... [5]``) is read right.
    """
    if not isinstance(text, str):
        return None
    try:
        m = _SCORE_LINE.search(text) or _BRACKETED_INT.search(text)
        if m:
            return float(int(m.group(1)))
        ints = [int(x) for x in _INT.findall(text)]
        return float(statistics.fmean(ints)) if ints else None
    except (ValueError, OverflowError):  # integers too long to convert: no usable score
        return None
