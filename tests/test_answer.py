"""The answer format has one home (issue 20): votabench.answer writes what it reads, and every reader of a
step (the simulator's dispatch, error analysis, the session, the collector) uses its rules."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from votabench import answer, vocab
from votabench.world import facts, skills

ROOT = Path(__file__).resolve().parents[1]

# Every object word a scene's Object List can hold (multi-word ones and ``CD`` included).
OBJECT_WORDS = sorted({*facts.WORD_TO_TYPE, *facts.TYPE_TO_WORD.values()})
# Words of other vocabularies: lowercase, single-spaced, never naming ``done`` (which ends any step).
_word = st.text(alphabet="abcdefghijklmnopqrstuvwxyz", min_size=1, max_size=8)
OTHER_WORDS = st.lists(_word, min_size=1, max_size=3).map(" ".join).filter(lambda w: "done" not in w)
# A reasoning line as a model writes one: any text on one line that names no Action/Object field.
REASONING = st.text(st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp")), max_size=60).filter(
    lambda r: "Action:" not in r and "Object:" not in r
)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(vocab.SKILLS),
    st.sampled_from(OBJECT_WORDS) | OTHER_WORDS,
    st.none() | REASONING,
)
def test_format_then_parse_gives_the_step_back(skill: str, obj: str, reasoning: str | None) -> None:
    step = f"{skill} {obj}"
    text = answer.format(step, reasoning)
    parsed = answer.parse(text, [*OBJECT_WORDS, obj])
    assert parsed.step == step and parsed.ok, text
    assert (parsed.action, parsed.object) == (skill, obj)
    if reasoning is None or reasoning.strip():
        assert parsed.reasoning == (None if reasoning is None else reasoning.strip())
    else:  # the reference's pattern lets an empty reasoning run on over the fields: only the step is kept
        assert parsed.reasoning == f"Action: {skill}\nObject: {obj}"
    assert answer.is_complete(text + "\n") and not parsed.reference_crash


@pytest.mark.parametrize("step", ["done", "done apple", "find undone", " done "])
def test_a_step_that_ends_the_episode_is_written_as_done(step: str) -> None:
    text = answer.format(step, "All parts of the goal hold.")
    assert text == "Reasoning: All parts of the goal hold.\nAction: done\nObject: none"
    assert answer.parse(text, OBJECT_WORDS).step == vocab.DONE


def test_is_done_is_the_reference_substring_rule() -> None:
    for step in ("done", "done apple", "undone", "find done"):
        assert answer.is_done(step)
    for step in ("Done", "DONE", "find apple", "", "don e"):
        assert not answer.is_done(step)


def test_split_step_is_the_simulators_prefix_dispatch() -> None:
    assert answer.split_step("pick up the apple") == ("pick up", "the apple")
    assert answer.split_step("turn off  lamp") == ("turn off", " lamp")  # the text after one space, as is
    for text in (" find apple", "Find apple", "find", "findapple", "drop apple", ""):
        assert answer.split_step(text) is None
    # Any order of the skill words dispatches the same (no "{skill} " is a prefix of another).
    assert answer.split_step("slice tomato", vocab.PROMPT_SKILLS) == answer.split_step("slice tomato")


@settings(max_examples=500, deadline=None)
@given(
    st.lists(
        st.sampled_from([*vocab.SKILLS, "drop", "the", "a", "apple", "Find", "done", " ", "  "]), max_size=5
    ).map("".join)
    | st.text(max_size=20)
)
def test_the_simulator_dispatches_what_split_step_reads(text: str) -> None:
    parsed = skills.parse_step(text)
    hit = answer.split_step(text)
    if hit is not None:
        assert parsed is not None and parsed.skill == hit[0]
    else:
        assert parsed is None or parsed.skill == "drop"


@pytest.mark.parametrize(
    ("step", "fields"),
    [
        ("pick up apple", ("pick up", "apple")),
        ("  put down butter knife ", ("put down", "butter knife")),
        ("find CD", ("find", "CD")),
        ("dance apple", ("dance", "apple")),  # no skill: split at the first space
        ("dance", ("dance", "none")),
    ],
)
def test_action_object(step: str, fields: tuple[str, str]) -> None:
    assert answer.action_object(step) == fields


def test_an_answer_without_reasoning_has_two_lines() -> None:
    assert answer.format("open fridge") == "Action: open\nObject: fridge"
    assert answer.format("open fridge", "") == "Reasoning: \nAction: open\nObject: fridge"


def test_reasoning_of_stops_at_the_action_line() -> None:
    assert answer.reasoning_of("Reasoning: a\n b\n  Action: find\nObject: x") == "a\n b"
    assert answer.reasoning_of("reasoning: lower case\nAction: find") is None  # the field is case-sensitive
    assert answer.reasoning_of(None) is None


def _sources() -> list[Path]:
    files = [*(ROOT / "votabench").rglob("*.py"), *(ROOT / "plugins").rglob("*.py")]
    return [p for p in files if p != ROOT / "votabench" / "answer.py"]


# The answer format's rules as source text: the done rule, an answer-field regex, an answer writer.
_COPIES = {
    "done rule": re.compile(r"""["']done["']\s+(?:not\s+)?in\b"""),
    "field regex": re.compile(r"""(?:Reasoning|Action|Object):\\s\*"""),
    "answer writer": re.compile(r"""f["']Reasoning: \{"""),
}


@pytest.mark.parametrize("what", sorted(_COPIES))
def test_no_module_writes_its_own_copy_of_the_format(what: str) -> None:
    pattern = _COPIES[what]
    found = [p.relative_to(ROOT).as_posix() for p in _sources() if pattern.search(p.read_text("utf-8"))]
    assert found == [], f"{what} written outside votabench/answer.py: {found}"
