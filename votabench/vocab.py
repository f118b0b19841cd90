"""The benchmark's vocabulary, in one place: skills, the output limit, observation and prompt modes and
their defaults, option booleans, and process-independent seeds.

A leaf module: it imports nothing from the rest of votabench, so ``world/``, ``data/``, the policies and
the plugins can all read it. Change a rule here and every reader follows (issue 12.1).
"""

from __future__ import annotations

import hashlib
import random
from typing import Literal, get_args

# The 8 skills in the reference evaluator's dispatch order (docs/semantics.md §2): the order its prefix
# tests run in, and the order of the "expected a skill (...)" message.
SKILLS: tuple[str, ...] = ("find", "pick up", "put down", "open", "close", "turn on", "turn off", "slice")
DONE = "done"
# The prompt's Action List, in the reference planner's order (slice before the toggles), ``done`` last.
# The same words as SKILLS: only the order differs, and the order is part of the prompt text.
PROMPT_SKILLS = ("find", "pick up", "put down", "open", "close", "slice", "turn on", "turn off")
ACTION_LIST: tuple[str, ...] = (*PROMPT_SKILLS, DONE)

# The reference evaluator's limit of planner outputs per episode (``alfred_evaluator_former.py``),
# ``done`` and invalid outputs included.
MAX_OUTPUTS = 25

ObservationMode = Literal["text", "image", "both", "none"]
OBSERVATION_MODES: tuple[str, ...] = get_args(ObservationMode)
DEFAULT_OBSERVATION: ObservationMode = "text"  # what a backend renders when no one says otherwise

# The planner prompt's modes (votabench.policies.prompts); a model policy given none uses the default.
PromptMode = Literal["zero-shot", "icl", "sft"]
PROMPT_MODES: tuple[PromptMode, ...] = get_args(PromptMode)
DEFAULT_PROMPT_MODE: PromptMode = "icl"

_TRUE = frozenset({"1", "true", "yes", "on"})
_FALSE = frozenset({"0", "false", "no", "off"})


def parse_bool(value: object) -> bool:
    """An option's boolean: a bool, or ``1/true/yes/on`` / ``0/false/no/off`` (any case and spacing, as
    ``--policy-arg`` and rule specs spell them). Anything else raises ValueError.

    >>> parse_bool(" Yes "), parse_bool(0), parse_bool(False)
    (True, False, False)
    """
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise ValueError(f"{value!r} is not true or false (use one of 1/0, true/false, yes/no, on/off)")


ByteOrder = Literal["little", "big"]


def seed_hash(*parts: object, sep: str = "\x1f", byteorder: ByteOrder = "little") -> int:
    """A 64-bit seed from ``parts``, the same in every process (``hash()`` is salted per process).

    ``sep`` and ``byteorder`` exist because recorded results depend on them: the world's layouts use
    ``":"``/``"big"``, the random policy and the ICL example order ``"\\x1f"``/``"little"``, the tree-search
    sampler ``"\\x1f"``/``"big"``. A new caller takes the defaults.
    """
    digest = hashlib.sha256(sep.join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:8], byteorder)


def stable_rng(*parts: object, sep: str = "\x1f", byteorder: ByteOrder = "little") -> random.Random:
    """A ``random.Random`` seeded with :func:`seed_hash` of ``parts``."""
    return random.Random(seed_hash(*parts, sep=sep, byteorder=byteorder))


__all__ = [
    "ACTION_LIST",
    "DEFAULT_OBSERVATION",
    "DEFAULT_PROMPT_MODE",
    "DONE",
    "MAX_OUTPUTS",
    "OBSERVATION_MODES",
    "PROMPT_MODES",
    "PROMPT_SKILLS",
    "SKILLS",
    "ObservationMode",
    "PromptMode",
    "parse_bool",
    "seed_hash",
    "stable_rng",
]
