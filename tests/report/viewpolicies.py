"""A policy whose answers are hostile markup, for the viewer's escaping tests (a model's answer is
untrusted text: it may hold anything a page could mistake for its own markup or script)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from votabench.policies.base import AgentInput, PolicyOutput

PWNED = "pwned"
# A raw answer that would close the page's script element, start one of its own, add an image whose
# error handler runs script, open a comment, and hide or reorder text with bidi controls and a
# zero-width space.
HOSTILE_RAW = (
    f'Reasoning: </script><script>document.title="{PWNED}"</script>'
    f"<img src=x onerror=\"document.title='{PWNED}'\"> <!-- & \"quoted\" 'single'\n"
    "\u202eevil reversed\u202c then \u2066isolated\u2069 and zero\u200bwidth, \u200fRLM\n"
    "Action: find\nObject: {obj}"
)
# An output whose step text is markup (no skill: the session records it as invalid, as it was said).
HOSTILE_STEP = f"<img src=x onerror=\"document.title='{PWNED}'\">"
HOSTILE_META = {"action": "</script><b>bold</b>", "object": "\u202eX", "reasoning": "<!-- -->"}


class Hostile:
    """Finds the first object of the Object List (the raw answer says so inside hostile text), then
    says a markup step, then done."""

    name = "hostile"

    def __init__(self, **options: Any) -> None:
        self.options = options

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        out = []
        for i in inputs:
            obj = i.observation.object_words[0]
            n = len(i.history)
            if n == 0:
                out.append(
                    PolicyOutput(
                        step=f"find {obj}", raw=HOSTILE_RAW.replace("{obj}", obj), meta=dict(HOSTILE_META)
                    )
                )
            elif n == 1:
                out.append(PolicyOutput(step=HOSTILE_STEP, raw=HOSTILE_STEP))
            else:
                out.append(PolicyOutput(step="done", raw="Action: done\u202e"))
        return out
