"""Prompt building: the three modes' fields, history lines, template files, ICL examples, judge prompt."""

from __future__ import annotations

from pathlib import Path

import pytest

from votabench.data import ExamplePlan, load_icl_examples
from votabench.policies.base import HistoryItem
from votabench.policies.prompts import (
    ACTIONS,
    PromptBuilder,
    PromptError,
    build_judge_prompt,
    build_prompt,
    format_examples,
    format_history,
    load_template,
)

HISTORY = [
    HistoryItem("find apple", "success "),
    HistoryItem("pick up fridge", "failed because Cannot find Fridge"),
]
OBJECTS = ["apple", "counter top", "fridge"]
EXAMPLES = [
    ExamplePlan("Put a mug in the sink.", ("find mug", "pick up mug", "find sink", "put down mug", "done"))
]


def test_zero_shot_has_the_reference_fields_in_order() -> None:
    text = build_prompt("zero-shot", "  Put a washed apple in the fridge. ", HISTORY, OBJECTS)
    fields = ["Main Goal: Put a washed apple in the fridge.", "Previous Step Details:", "Action List: ",
              "Object List: ['apple', 'counter top', 'fridge']", "Reasoning:", "Action:",
              "Object:"]  # fmt: skip
    positions = [text.index(f) for f in fields]
    assert positions == sorted(positions)
    assert f"Action List: {list(ACTIONS)!r}" in text
    assert (
        "#Step 1: find apple (this action success )\n#Step 2: pick up fridge (this action failed because"
        in text
    )
    assert "Example 1" not in text and "{" not in text  # no example block, no unfilled placeholder


def test_icl_inserts_the_example_plans_after_the_first_paragraph() -> None:
    text = build_prompt("icl", "Put a washed apple in the fridge.", [], OBJECTS, examples=EXAMPLES)
    assert text.index("Example 1\nGoal: Put a mug in the sink.\nPlan:\n1. find mug") < text.index(
        "Main Goal:"
    )
    assert "5. done" in text and "(no steps yet)" in text


def test_sft_format_and_its_open_parenthesis() -> None:
    text = build_prompt("sft", "Place a cooked apple inside the fridge.", HISTORY, OBJECTS)
    assert (
        "### Goal: Place a cooked apple inside the fridge.\n### Previous Steps:\n#Step 1: find apple" in text
    )
    # The reference's SFT history lines lack the closing parenthesis; models trained on them expect that.
    assert "#Step 1: find apple (this action success \n" in text
    assert text.rstrip().endswith("Reasoning:\nAction:\nObject:")
    assert format_history([], "sft") == "" and format_history([], "icl") == "(no steps yet)"


def test_mode_names_and_errors() -> None:
    assert PromptBuilder("zero_shot").mode == "zero-shot" and PromptBuilder("5-shot").mode == "icl"
    with pytest.raises(PromptError, match="unknown prompt mode"):
        build_prompt("chain-of-thought", "g", [], OBJECTS)


def test_user_template_file(tmp_path: Path) -> None:
    path = tmp_path / "mine.txt"
    path.write_text(
        'GOAL={goal} | STEP {step_number} | {history} | {objects} | {"json": {"kept": true}} | {other}'
    )
    builder = PromptBuilder("sft", template=str(path))
    text = build_prompt("sft", "Cool a tomato.", HISTORY, OBJECTS, template=builder.template)
    assert text.startswith(
        "GOAL=Cool a tomato. | STEP 3 | #Step 1: find apple (this action success \n#Step 2"
    )
    assert '{"json": {"kept": true}} | {other}' in text  # unknown braces are left alone
    assert (
        builder.describe()["prompt_template_sha256"]
        != PromptBuilder("sft").describe()["prompt_template_sha256"]
    )
    bad = tmp_path / "bad.txt"
    bad.write_text("no goal placeholder here {history}")
    with pytest.raises(PromptError, match=r"no \{goal\} placeholder; it has: history"):
        load_template(str(bad))
    with pytest.raises(PromptError, match="neither a built-in name nor a file"):
        load_template(str(tmp_path / "missing.txt"))


def test_visible_text_placeholder(tmp_path: Path) -> None:
    from votabench.backends.base import Observation
    from votabench.data import load_episodes
    from votabench.policies.base import AgentInput

    path = tmp_path / "t.txt"
    path.write_text("Goal: {goal}\nYou see: {visible}\n{history}")
    ep = load_episodes("seen")[0]
    obs = Observation("Heat it.", "", ("apple",), 0, visible_text="an apple on the counter top")
    text = PromptBuilder("zero-shot", template=str(path))(AgentInput(0, ep, obs, []))
    assert text == "Goal: Heat it.\nYou see: an apple on the counter top\n(no steps yet)"


def test_values_are_not_rescanned_for_placeholders() -> None:
    text = build_prompt("zero-shot", "Put {objects} away", [], OBJECTS)
    assert "Main Goal: Put {objects} away" in text


def test_icl_examples_come_from_the_expert_on_train_episodes() -> None:
    from votabench.data import all_scenes, get_episode, load_episodes
    from votabench.data.examples import plan_icl_examples

    examples = load_icl_examples()
    assert len(examples) == 5
    assert len({get_episode(ex.episode_id, "train").task_type for ex in examples}) == 5  # five task types
    for ex in examples:
        assert ex.steps[-1] == "done" and len(ex.steps) >= 3
        assert all(s.split()[0] in {a.split()[0] for a in ACTIONS} for s in ex.steps)
        assert get_episode(ex.episode_id, "train").instruction == ex.goal
    # The built plans are what the expert plans today (a simulator change shows here, not in old caches).
    assert plan_icl_examples(load_episodes("train"), all_scenes()) == examples
    # The default ICL prompt formats them, in both worlds, and plans nothing itself.
    text = PromptBuilder("icl").template
    assert "{examples}" in text
    block = format_examples(examples)
    assert block.startswith("Example 1\nGoal: ") and block.count("\nPlan:\n1. ") == 5
    for visible in (None, "an apple on the counter top"):
        assert block in build_prompt("icl", "Heat it.", [], OBJECTS, visible=visible)


def test_judge_prompt_structure() -> None:
    text = build_judge_prompt("Put a mug in the sink.", HISTORY, "find sink", "success ", "The mug is held.")
    for part in ("### Goal: Put a mug in the sink.", "#Step 2: pick up fridge", "Step: find sink",
                 "Execution result: success", "State after the step: The mug is held.", "Goal Progress (1-5)",
                 "Goal Progress Score:"):  # fmt: skip
        assert part in text
    assert "[1]" in text and "[5]" in text and "{" not in text
