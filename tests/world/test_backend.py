"""The symbolic backend's protocol surface: observations, info, describe, rules, image mode."""

from __future__ import annotations

import pytest

from votabench.backends.base import Backend
from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes, load_scene
from votabench.world import facts
from votabench.world.rules import PRESETS, Rules


def test_implements_the_backend_protocol():
    assert isinstance(SymbolicBackend(), Backend)


def test_reset_observation_object_words_are_the_sorted_scene_words():
    e = load_episodes("seen")[10]
    obs = SymbolicBackend().reset(e, 0)
    scene = load_scene(e.scene)
    expected = sorted({facts.TYPE_TO_WORD[t] for t in scene.object_types if t in facts.TYPE_TO_WORD})
    assert list(obs.object_words) == expected
    assert set(obs.object_words) <= set(facts.PROMPT_VOCABULARY)
    assert obs.instruction == e.instruction and obs.feedback == "" and obs.step_index == 0
    assert obs.visible_text and obs.visible_text.startswith("You are at")
    assert obs.image is None


def test_step_counts_and_feedback():
    e = load_episodes("unseen")[0]
    be = SymbolicBackend()
    be.reset(e, 0)
    r = be.step(e.expert_plan[0])
    assert r.success and r.outcome == "success" and r.message == "" and r.observation.step_index == 1
    assert r.category == "ok" and r.skill == "find" and r.observation.feedback == ""


def test_describe_is_deterministic_and_follows_the_state():
    e = load_episodes("seen")[0]
    a, b = SymbolicBackend(), SymbolicBackend()
    a.reset(e, 1)
    b.reset(e, 1)
    texts = []
    for s in e.expert_plan[:6]:
        a.step(s)
        b.step(s)
        assert a.describe() == b.describe()
        texts.append(a.describe())
    assert "The butter knife is held." in texts[1]
    assert any("fridge is open" in t for t in texts)


def test_observation_none_and_image_modes():
    e = load_episodes("seen")[3]
    be = SymbolicBackend(observation="none")
    obs = be.reset(e, 0)
    assert obs.visible_text is None and obs.image is None
    img = SymbolicBackend(observation="both").reset(e, 0)
    assert img.image is not None and img.image.size[0] > 0 and img.visible_text


def test_bad_observation_mode_and_rules_are_clear_errors():
    with pytest.raises(ValueError, match="observation"):
        SymbolicBackend(observation="video")
    with pytest.raises(ValueError, match="unknown rules preset"):
        Rules.resolve("fast")
    with pytest.raises(ValueError, match="unknown rule"):
        Rules.resolve("reference:knife=true")
    with pytest.raises(ValueError, match="choose one of"):
        Rules.resolve("reference:lamp_visibility=everywhere")
    with pytest.raises(ValueError, match=r"remap_calls. was removed: .*parse_retries"):
        Rules.resolve("reference:remap_calls=false")
    with pytest.raises(ValueError, match="object_list_order' was removed"):
        Rules.resolve({"object_list_order": "sorted"})


def test_rules_presets_and_overrides():
    assert Rules.resolve("reference") == Rules() == Rules.resolve(None)
    r = Rules.resolve("reference:slice_requires_knife=true,nested_containment=1")
    assert r.slice_requires_knife and r.nested_containment and r.name().startswith("reference:")
    for name, preset in PRESETS.items():
        assert Rules.resolve(name) == preset and preset.name() == name
    assert Rules.resolve(r.to_dict()) == r


def test_step_before_reset_is_a_clear_error():
    from votabench.errors import VotabenchError

    with pytest.raises(VotabenchError, match="reset"):
        SymbolicBackend().step("find apple")


def test_nested_containment_flag_changes_the_goal():
    from world_helpers import backend_for, make_episode

    objs = [
        ("table", "DiningTable", "static"),
        ("counter", "CounterTop", "static"),
        ("plate", "Plate", "in:table"),
        ("apple", "Apple", "in:counter"),
    ]
    ep = make_episode(obj="Apple", parent="DiningTable")
    for rules, expect in (("reference", False), ("reference:nested_containment=true", True)):
        be, _ = backend_for(objs, episode=ep, rules=rules)
        for s in ("find an apple", "pick up the apple", "find a plate", "put down the apple"):
            assert be.step(s).success
        assert be.goal_satisfied() is expect


def test_substring_goal_matching_knife_matches_butter_knife():
    from world_helpers import backend_for, make_episode

    objs = [
        ("counter", "CounterTop", "static"),
        ("drawer", "Drawer", "static"),
        ("bk", "ButterKnife", "in:counter"),
    ]
    be, _ = backend_for(objs, episode=make_episode(obj="Knife", parent="Drawer"))
    for s in (
        "find a butter knife",
        "pick up the butter knife",
        "find a drawer",
        "open the drawer",
        "put down the knife",
    ):
        assert be.step(s).success
    assert be.goal_satisfied()


def test_lamp_visibility_rule():
    from world_helpers import backend_for, make_episode

    objs = [
        ("desk", "Desk", "static"),
        ("sofa", "Sofa", "static"),
        ("lamp", "DeskLamp", "in:desk"),
        ("book", "Book", "in:sofa"),
    ]
    ep = make_episode("look_at_obj_in_light", obj="Book", parent=None, toggle="DeskLamp")
    for rules, expect in (("reference", False), ("reference:lamp_visibility=room", True)):
        be, _ = backend_for(objs, episode=ep, rules=rules)
        for s in ("find a desk lamp", "turn on the desk lamp", "find a book", "pick up the book"):
            assert be.step(s).success
        assert be.goal_satisfied() is expect


def test_describe_exact_text_of_a_hand_made_world():
    from world_helpers import KITCHEN, backend_for

    be, ix = backend_for(list(KITCHEN))
    assert be.describe() == "You are at the starting position. Nothing is held."
    be.step("find a counter top")
    assert be.describe() == (
        "You are at the counter top. The counter top has an apple, a butter knife, a plate and a pan on it. "
        "Nothing is held."
    )
    for s in (
        "pick up the apple",
        "find a microwave",
        "open the microwave",
        "put down the apple",
        "close the microwave",
        "turn on the microwave",
    ):
        assert be.step(s).success, s
    assert be.describe() == "You are at the microwave. The microwave is closed and on. Nothing is held."
    be.step("open the microwave")
    assert be.describe() == (
        "You are at the microwave. The microwave is open and on, with a heated apple inside. Nothing is held."
    )
    st = be.state  # the query API the renderer and the analysis use
    assert st.place_object() == ix["microwave"]
    assert st.visible_objects() == [ix["microwave"], ix["apple"]]
    assert st.tags(ix["microwave"]) == ("open", "on") and st.tags(ix["apple"]) == ("heated",)
    assert st.contents(ix["microwave"]) == [ix["apple"]] and st.parent(ix["apple"]) == ix["microwave"]
    assert st.label(ix["s1"]) == "apple slice"


def test_state_and_backend_pickle_for_worker_processes():
    import pickle

    e = load_episodes("seen")[0]
    be = SymbolicBackend()
    be.reset(e, 0)
    be.step(e.expert_plan[0])
    st = pickle.loads(pickle.dumps(be.state))
    assert st.snapshot() == be.state.snapshot()
    be2 = pickle.loads(pickle.dumps(be))
    assert be2.describe() == be.describe()
    for s in e.expert_plan[1:]:
        be2.step(s)
    assert be2.goal_satisfied()
