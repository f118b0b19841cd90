"""Text-world prompts: the observation text stands where a VLM sees the image, chosen by default."""

from __future__ import annotations

import pytest

from votabench.backends.base import Observation
from votabench.data import load_episodes
from votabench.policies.base import AgentInput, HistoryItem
from votabench.policies.parsing import parse_response
from votabench.policies.prompts import (
    ACTIONS,
    RECENT_STEPS,
    PromptBuilder,
    build_judge_prompt,
    build_prompt,
    build_state_prompt,
    builtin_template,
    format_recent,
    wants_reasoning,
)

SEEN = "You are at the fridge. The fridge is closed. The apple is held."
HISTORY = [HistoryItem(f"find thing{i}", "success ") for i in range(6)] + [
    HistoryItem("open fridge", "failed because Cannot open"),
]
OBJECTS = ("apple", "fridge")


def _input(visible: str | None, history: list[HistoryItem] | None = None) -> AgentInput:
    ep = load_episodes("seen")[0]
    obs = Observation("Put a cold apple on the table.", "", OBJECTS, 0, visible_text=visible)
    return AgentInput(0, ep, obs, list(history or []))


@pytest.mark.parametrize("mode", ["zero-shot", "icl", "sft"])
def test_builder_picks_the_text_world_when_the_observation_has_text(mode: str) -> None:
    b = PromptBuilder(mode)
    text = b(_input(SEEN, HISTORY))
    assert SEEN in text and "{" not in text
    assert b.describe()["prompt_template"] == f"{mode}-text"
    sha_text = b.describe()["prompt_template_sha256"]
    image = b(_input(None, HISTORY))  # no observation text (--observation image/none): the image wording
    assert SEEN not in image and b.describe()["prompt_template"] == mode
    assert b.describe()["prompt_template_sha256"] != sha_text
    assert "image" in builtin_template(mode, "image") and "image" not in builtin_template(mode, "text")


def test_full_text_templates_keep_the_reference_fields() -> None:
    text = build_prompt("zero-shot", "Cool an apple.", HISTORY, OBJECTS, visible=SEEN)
    fields = ["Main Goal: Cool an apple.", "Previous Step Details:", f"What the robot sees now: {SEEN}"]
    fields += [f"Action List: {list(ACTIONS)!r}", "Object List: ['apple', 'fridge']", "Reasoning:"]
    for field in fields:
        assert field in text
    assert "#Step 7: open fridge (this action failed because Cannot open)" in text


def test_compact_sft_text_prompt_and_its_short_answer() -> None:
    text = build_prompt("sft", "Cool an apple.", HISTORY, OBJECTS, visible=SEEN)
    assert text.startswith("### Goal: Cool an apple.\n### Last Steps:\n#4 find thing3: success\n")
    assert f"#7 open fridge: failed because Cannot open\n### Observation: {SEEN}\nReply" in text
    # Only the last steps: the state text says the rest.
    assert sum(line[1:2].isdigit() for line in text.splitlines() if line.startswith("#")) == RECENT_STEPS
    assert "Action List" not in text and "Object List" not in text and not wants_reasoning(text)
    custom = build_prompt("sft", "g", [], OBJECTS, template="{goal} | {object_names}")
    assert custom == "g | apple, fridge"
    assert text.rstrip().endswith("Action:\nObject:")
    assert format_recent([]) == "none"
    # The answer the collector writes for it parses as the runner parses answers.
    assert parse_response("Action: pick up\nObject: apple", list(OBJECTS)).step == "pick up apple"
    # The image world keeps the paper's format, reasoning line included.
    assert wants_reasoning(build_prompt("sft", "Cool an apple.", HISTORY, OBJECTS))


def test_explicit_world_and_custom_template(tmp_path) -> None:
    b = PromptBuilder("sft", world="image")
    assert SEEN not in b(_input(SEEN)) and b.describe()["prompt_template"] == "sft"
    path = tmp_path / "t.txt"
    path.write_text("{goal} | {recent}")
    custom = PromptBuilder("sft", template=str(path))
    assert custom(_input(SEEN, HISTORY[:1])) == "Put a cold apple on the table. | #1 find thing0: success"
    assert custom.describe()["prompt_template"] == "custom"


def test_state_and_judge_prompts_per_world() -> None:
    text = build_state_prompt("open fridge", SEEN)
    assert f"### Current State: {SEEN}\n### Step: open fridge" in text
    image = build_state_prompt("open fridge")
    assert "### Step: open fridge" in image and "Current State: <the current state>" in image
    judge = build_judge_prompt("Cool it.", HISTORY, "open fridge", "success ", SEEN, world="text")
    assert f"What the robot sees after the step: {SEEN}" in judge and "{" not in judge
