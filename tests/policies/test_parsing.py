"""Response parsing as the reference planner does it (docs/models.md), and the retry flow."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from votabench.answer import ParsedAnswer
from votabench.policies.parsing import RetryFlow, extract_score, parse_response
from votabench.policies.prompts import ACTIONS

OBJECTS = ["CD", "apple", "counter top", "fridge"]


@pytest.mark.parametrize(
    ("text", "step", "retry"),
    [
        ("Reasoning: get it.\nAction: find\nObject: apple", "find apple", None),
        ("Action: [pick up]\nObject: [apple]", "pick up apple", None),  # bracketed values win
        ("Action: [find] now\nObject: apple", "", "remap"),  # brackets not closing the line: taken verbatim
        ("Action: FIND\nObject: Counter Top", "find counter top", None),  # lowercased
        ("Action: find\nObject: CD", "find CD", None),  # CD keeps its case
        ("Action: find\nObject: cd", "", "remap"),  # ... and only that spelling is listed
        ("Action: done\nObject: none", "done", None),
        ("Action: done\nObject: -", "done", None),
        ("Action: Done\nObject: apple", "done apple", None),  # 'done' checked before lowercasing
        ("Action: Done\nObject: None", "", "remap"),
        ("Action: done\nObject:", "", "regen"),  # an empty object goes to regen, even for done
        ("Action:\nfind\nObject: apple", "find apple", None),  # \s* crosses the newline
        ("Action: grab\nObject: apple", "", "remap"),
        ("Action: find\nObject: spaceship", "", "remap"),
        ("Action: find", "", "regen"),
        ("", "", "regen"),
        ("I think we should find the apple.", "", "regen"),
        ("Action: find\nObject: apple\nAction: open\nObject: fridge", "find apple", None),  # first match only
        ("Action:   turn on  \nObject:  apple  ", "turn on apple", None),  # stripped
    ],
)
def test_reference_cases(text: str, step: str, retry: str | None) -> None:
    p = parse_response(text, OBJECTS)
    assert (p.step, p.retry) == (step, retry)
    assert (p.error is None) == (step != "")


def test_fields_are_kept_as_written() -> None:
    p = parse_response("Reasoning: first line\nsecond line\nAction: Find\nObject: Apple", OBJECTS)
    assert p == ParsedAnswer(
        step="find apple", action="Find", object="Apple", reasoning="first line\nsecond line"
    )
    assert parse_response(None, OBJECTS).error == "empty response"  # type: ignore[arg-type]


@settings(max_examples=300, deadline=None)
@given(st.text(), st.lists(st.text(max_size=12), max_size=5))
def test_never_raises_on_arbitrary_text(text: str, objects: list[str]) -> None:
    p = parse_response(text, objects)
    assert isinstance(p.step, str)
    if p.step and p.step != "done":  # a usable step is always a listed action and a listed object
        assert any(p.step == f"{a} {o}" for a in ACTIONS for o in objects)
    assert (p.error is None) == bool(p.step)
    extract_score(text)  # never raises either


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(ACTIONS[:-1]), st.sampled_from(OBJECTS), st.text(alphabet=" \t", max_size=3))
def test_any_valid_pair_parses(action: str, obj: str, pad: str) -> None:
    text = f"Reasoning: x\nAction:{pad}{action}{pad}\nObject: [{obj}]"
    assert parse_response(text, OBJECTS).step == f"{action} {obj}"


def test_retry_flow_follows_the_reference() -> None:
    flow = RetryFlow("Action: grab\nObject: apple", OBJECTS, retries=2)
    assert "'grab'" in flow.pending and "['CD', 'apple', 'counter top', 'fridge']" in flow.pending
    flow.feed("")  # the remap answer is empty: next comes a regen that quotes it
    assert flow.parsed.retry == "regen" and "--- answer ---" in flow.pending
    flow.feed("Action: pick up\nObject: apple")
    assert flow.pending is None and flow.parsed.step == "pick up apple"
    assert [e["kind"] for e in flow.exchanges] == ["remap", "regen"]
    assert flow.meta()["retries"][1]["step"] == "pick up apple"


def test_retry_flow_stops_after_its_budget_and_on_errors() -> None:
    flow = RetryFlow("nothing", OBJECTS, retries=2)
    flow.feed("still nothing")
    flow.feed("and again")
    assert flow.pending is None and flow.parsed.step == "" and len(flow.exchanges) == 2
    with pytest.raises(RuntimeError):
        flow.feed("more")
    flow = RetryFlow("nothing", OBJECTS, retries=2)
    flow.feed(None, error="request failed: HTTP 500")
    assert flow.pending is None and flow.exchanges[0]["error"] == "request failed: HTTP 500"
    assert RetryFlow("Action: find\nObject: apple", OBJECTS).pending is None
    assert RetryFlow("nothing", OBJECTS, retries=0).pending is None


@pytest.mark.parametrize(
    ("text", "score"),
    [
        ("Analysis: fine.\nGoal Progress Score: [4]", 4.0),
        (
            "Scale [1]..[5]. Analysis: ok. Goal Progress Score: [3]",
            3.0,
        ),  # the score line wins over a quoted scale
        ("I'd say [2] overall", 2.0),
        ("between 3 and 4", 3.5),  # no brackets: the mean of all integers
        ("no number", None),
        ("", None),
        ("9" * 5000, None),  # too long to convert: no score rather than a crash
    ],
)
def test_extract_score(text: str, score: float | None) -> None:
    assert extract_score(text) == score
