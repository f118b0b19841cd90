"""The reference planner's follow-ups to an unusable answer (docs/models.md), and the judge's score.

Answers are read by :func:`votabench.answer.parse` (``parse_response`` here, the name the policies use):
its ``retry`` says which follow-up the reference would send to the model (``remap`` when both values are
there but not in the lists, ``regen`` when one is missing). :class:`RetryFlow` runs those follow-ups: the
policy asks the same model, feeds the answer back, and records every exchange in the output's ``meta``;
retries are not steps.

The reference makes 3 parse attempts; the answer to its third follow-up is never parsed, so we do not
send it: ``retries=2`` is the reference's flow, ``retries=0`` parses the first answer only.
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from votabench.answer import ParsedAnswer, reference_parser_crashes
from votabench.answer import parse as parse_response
from votabench.policies.prompts import regen_prompt, remap_prompt

REFERENCE_RETRIES = 2


def follow_up_cap(value: object, max_tokens: int) -> int:
    """The new-token cap of remap/regen answers: ``value`` (``follow_up_tokens``), or ``max_tokens`` when
    it is None (the reference protocol: a follow-up may be as long as a first answer)."""
    if value is None or value == "":
        return max_tokens
    try:
        cap = int(str(value))
    except ValueError:
        raise ValueError(f"follow_up_tokens must be a whole number of tokens, got {value!r}") from None
    if cap < 1:
        raise ValueError(f"follow_up_tokens must be at least 1, got {value!r}")
    return cap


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
    parsed: ParsedAnswer = field(init=False)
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


__all__ = [
    "RECORDED_PROMPT_CHARS",
    "REFERENCE_RETRIES",
    "RetryFlow",
    "clip_text",
    "extract_score",
    "parse_response",
    "reference_parser_crashes",
]
