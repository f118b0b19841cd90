"""The built episode set matches the paper and the reference evaluator's data (docs/data.md)."""

from __future__ import annotations

import json
from statistics import mean

import pytest

from votabench.data import LABEL_ORDER, get_episode, load_episodes, load_scene
from votabench.data import paths as data_paths
from votabench.data.load import ensure_built
from votabench.errors import UnknownEpisodeError

# The paper's table, in its column order (Examine, Pick, Stack, Clean, Heat, Cool).
PAPER_COUNTS = {"seen": (72, 84, 48, 112, 107, 126), "unseen": (141, 77, 70, 113, 136, 109)}
PAPER_MEAN_LSTAR_SEEN = (4.00, 4.46, 10.60, 12.66, 18.35, 15.48)


@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_per_type_counts_equal_the_paper(split):
    eps = load_episodes(split)
    counts = tuple(sum(e.type_label == label for e in eps) for label in LABEL_ORDER)
    assert counts == PAPER_COUNTS[split]
    assert len(eps) == sum(PAPER_COUNTS[split]) == {"seen": 549, "unseen": 646}[split]


def test_mean_expert_length_per_type_in_seen_equals_the_paper():
    eps = load_episodes("seen")
    means = tuple(round(mean(e.expert_length for e in eps if e.type_label == lab), 2) for lab in LABEL_ORDER)
    assert means == PAPER_MEAN_LSTAR_SEEN


@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_every_valid_episode_has_an_instruction_and_a_plan(split):
    for e in load_episodes(split):
        assert e.instruction.strip() and e.instruction_source == "human", e.id
        assert e.expert_plan and all(s.strip() for s in e.expert_plan), e.id
        assert e.expert_length == len(e.expert_plan)
        assert not any(s.strip().lower() == "done" for s in e.expert_plan)
        assert e.id == f"{e.trial_id}#{e.repeat_idx}" and e.task.endswith(e.trial_id)
        assert e.split == split and load_scene(e.scene).number == e.scene


def test_two_object_tasks_are_excluded_and_ids_unique():
    for split in ("seen", "unseen", "train"):
        eps = load_episodes(split)
        assert all(e.task_type != "pick_two_obj_and_place" for e in eps)
        assert len({e.id for e in eps}) == len(eps)


def test_train_episodes_have_template_instructions_and_no_plan():
    eps = load_episodes("train")
    assert len(eps) == 14529
    assert all(e.instruction_source == "template" and e.instruction and e.expert_length is None for e in eps)


def test_goal_params_from_the_task_folder():
    heat = next(
        e for e in load_episodes("seen") if "PotatoSliced" in e.task and e.task_type.startswith("pick_heat")
    )
    assert heat.goal.object == "Potato" and heat.goal.sliced and heat.goal.object_target == "PotatoSliced"
    look = load_episodes("seen", types=["Examine & Light"])[0]
    assert look.goal.parent is None and look.goal.toggle in ("DeskLamp", "FloorLamp")
    stack = load_episodes("unseen", types=["pick_and_place_with_movable_recep"])[0]
    assert stack.goal.mrecep and stack.goal.parent


def test_filters_and_lookup():
    heat = load_episodes("seen", types=["heat & place"])
    assert len(heat) == 107 and {e.type_label for e in heat} == {"Heat & Place"}
    kitchen1 = load_episodes("seen", scenes=[1])
    assert kitchen1 and all(e.scene == 1 and e.room_type == "kitchen" for e in kitchen1)
    ids = [heat[3].id, heat[0].id]
    assert [e.id for e in load_episodes("seen", ids=ids)] == ids  # given order kept
    assert get_episode(heat[0].id).id == heat[0].id
    with pytest.raises(UnknownEpisodeError, match="not in split"):
        load_episodes("seen", ids=["trial_nope#0"])
    with pytest.raises(ValueError, match="unknown split"):
        load_episodes("valid")


def test_scenes_have_objects_and_receptacles():
    s = load_scene(1)
    assert s.name == "FloorPlan1" and s.room_type == "kitchen" and s.seen
    assert "Apple" in s.object_types and any(r.type == "SinkBasin" for r in s.receptacles)
    assert not load_scene(10).seen and load_scene(424).room_type == "bathroom"


def _anomalies() -> list[dict]:
    ensure_built()
    return json.loads((data_paths.built_dir() / "build.json").read_text())["anomalies"]


def test_anomalies_are_recorded_exactly():
    an = _anomalies()
    truncated = [a for a in an if a["kind"] == "truncated-instruction"]
    assert [(a["where"], a["detail"]) for a in truncated] == [
        ("seen:trial_T20190908_175253_104175#1", "'Put a' (Clean & Place)")
    ]
    # Not silently fixed: the episode keeps its upstream text.
    assert get_episode("trial_T20190908_175253_104175#1", "seen").instruction == "Put a"
    over = [a for a in an if a["kind"] == "plan-exceeds-step-limit"]
    assert len(over) == 12
    assert sum(a["where"].startswith("seen:") for a in over) == 9
    assert sum(a["where"].startswith("unseen:") for a in over) == 3
    for a in over:
        split, eid = a["where"].split(":")
        e = get_episode(eid, split)
        assert e.expert_length > 25 and a["detail"] == f"{e.expert_length} steps > 25 ({e.type_label})"
        assert e.type_label in ("Heat & Place", "Cool & Place")  # upstream plans: heat <= 28, cool <= 26
    at_limit = [a for a in an if a["kind"] == "plan-at-step-limit"]
    assert len(at_limit) == 3 and all(a["where"].startswith("unseen:") for a in at_limit)


def test_truncation_heuristic_has_no_false_positives_on_all_upstream_texts(upstream_dir):
    from votabench.data.build import _looks_truncated

    flagged = []
    for split in ("seen", "unseen"):
        entries = json.loads(
            (upstream_dir / f"resource/alfred_examples_for_prompt-valid_{split}.json").read_text()
        )
        flagged += [e["task description"] for e in entries if _looks_truncated(e["task description"])]
    assert flagged == ["Put a"]
    assert not _looks_truncated("Wash the fork.") and _looks_truncated("Put the apple in the")


def test_template_instructions_read_naturally():
    from votabench.data.build import template_instruction
    from votabench.data.models import GoalParams

    cool = GoalParams("Lettuce", sliced=True, parent="DiningTable")
    assert template_instruction("pick_cool_then_place_in_recep", cool, 0) == (
        "Chill the slice of lettuce and put it on the dining table."
    )
    heat = GoalParams("Potato", parent="Fridge")
    assert (
        template_instruction("pick_heat_then_place_in_recep", heat, 1) == "Put a warmed potato in the fridge."
    )
    lamp = GoalParams("CD", toggle="DeskLamp")
    assert (
        template_instruction("look_at_obj_in_light", lamp, 0)
        == "Examine the CD under the light of the desk lamp."
    )
