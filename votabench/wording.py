"""Small English helpers for messages: counts with the right noun form, a/an before a word, and an
option named as the reader passes it (a command's flag, or the Python API's parameter)."""

from __future__ import annotations

import os
from collections.abc import Callable

# Letters whose spoken name starts with a vowel sound: "an HD", "an SUV"; but "a CD", "a TV".
_VOWEL_SOUND_LETTERS = frozenset("AEFHILMNORSX")


def plural(n: int, singular: str, plural_form: str | None = None) -> str:
    """``1 published inconsistency``, ``2 published inconsistencies`` (``plural_form`` for irregulars)."""
    if n == 1:
        return f"{n} {singular}"
    if plural_form is None:
        if singular.endswith("y") and singular[-2:-1] not in "aeiou":
            plural_form = singular[:-1] + "ies"
        elif singular.endswith(("s", "x", "ch", "sh")):
            plural_form = singular + "es"
        else:
            plural_form = singular + "s"
    return f"{n} {plural_form}"


def a_an(word: str) -> str:
    """``word`` with its indefinite article: ``an apple``, ``a mug``, ``a CD``, ``an egg``."""
    if not word:
        return word
    first = word.split()[0]
    if first.isupper() and len(first) > 1:  # an acronym is spoken letter by letter
        return f"{'an' if first[0] in _VOWEL_SOUND_LETTERS else 'a'} {word}"
    return f"{'an' if first[0].lower() in 'aeiou' else 'a'} {word}"


# Set to "cli" by the `votabench` command for the time it runs (and so inherited by its worker processes).
MESSAGES_ENV = "VOTABENCH_MESSAGES"


def opt(cli: str, api: str) -> str:
    """How an error message names an option: ``cli`` (``--resume``) inside a ``votabench`` command,
    ``api`` (``resume=True``) for a caller of the Python API, who has no such flag to pass."""
    return cli if os.environ.get(MESSAGES_ENV) == "cli" else api


def use_cli_words() -> Callable[[], None]:
    """Name options by their flags until the returned function is called (the command's run)."""
    old = os.environ.get(MESSAGES_ENV)
    os.environ[MESSAGES_ENV] = "cli"

    def restore() -> None:
        if old is None:
            os.environ.pop(MESSAGES_ENV, None)
        else:
            os.environ[MESSAGES_ENV] = old

    return restore
