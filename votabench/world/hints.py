"""Hints from the human step descriptions: which receptacle they name after an object.

The receptacle words live in ``place_words.json`` beside this module (loaded once, at import): each word
with the receptacle types it names, longest first.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import TYPE_CHECKING

from votabench.world import facts

if TYPE_CHECKING:
    from votabench.data.models import Episode

# Receptacle words of the human step descriptions ("take the knife from the counter top"), longest first.
_PLACE_WORDS: tuple[tuple[str, tuple[str, ...]], ...] = tuple(
    (word, tuple(types))
    for word, types in json.loads(Path(__file__).with_name("place_words.json").read_text())["place_words"]
)
_PLACE_RE = re.compile(r"\b(" + "|".join(re.escape(w) for w, _ in _PLACE_WORDS) + r")\b")
_PLACE_TYPES = dict(_PLACE_WORDS)


def description_hints(episode: Episode, obj_type: str) -> tuple[str, ...]:
    """Receptacle types the human step descriptions name after the object ("the knife on the counter").

    Only a hint for rule P2: it narrows where a reachable object starts when the scene has such a
    receptacle; the plan rules decide everything else.
    """
    word = facts.step_word(obj_type).lower()
    keys = dict.fromkeys((word, word.split()[-1]))  # ordered: a set would follow PYTHONHASHSEED
    for desc in episode.step_descriptions:
        text = desc.lower()
        for key in keys:
            m = re.search(r"\b" + re.escape(key) + r"\b", text)
            if m:
                found = _PLACE_RE.findall(text, m.end())
                if found:
                    return _PLACE_TYPES[found[0]]
    return ()
