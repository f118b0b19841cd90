"""The skills' reference behaviour (docs/semantics.md §2): messages, instance choice, effects, rule flags."""

from __future__ import annotations

import pytest
from world_helpers import KITCHEN, backend_for, make_episode

from votabench.backends.base import GoalCondition
from votabench.world.skills import parse_step
from votabench.world.state import ABSENT, HELD


def steps(be, *texts):
    return [be.step(t) for t in texts]


def test_parse_strips_articles_and_maps_words_like_the_reference():
    assert parse_step("find a counter top").name == "CounterTop"
    assert parse_step("find an apple").name == "Apple"
    assert parse_step("pick up the butter knife").name == "ButterKnife"
    assert parse_step("turn on the COUNTER top").name == "CounterTop"
    assert parse_step("find CD").name == "CD"
    assert parse_step("find glassbottle").name == "Glassbottle"
    assert parse_step("slice the tomato").skill == "slice"
    assert parse_step("drop").skill == "drop"
    for bad in ("", "Find apple", "walk to apple", "done", "pick apple"):
        assert parse_step(bad) is None


def test_find_and_pick_up_and_put_down_on_a_receptacle(kitchen):
    be, ix = kitchen
    r = steps(be, "find an apple", "pick up the apple", "find a plate", "put down the apple")
    assert [x.success for x in r] == [True, True, True, True]
    assert [x.outcome for x in r] == ["success"] * 4 and [x.message for x in r] == [""] * 4
    assert be.state.loc[ix["apple"]] == ix["plate"]


def test_cannot_find_message_uses_the_capwords_name(kitchen):
    be, _ = kitchen
    r = be.step("find a dining table")
    assert (r.success, r.outcome, r.message) == (False, "failed", "Cannot find DiningTable")
    assert r.category == "unknown_object"
    assert be.step("pick up the tomato").message == "Cannot find Tomato to pick up"
    assert be.step("open the safe").message == "Cannot find Safe to open"
    assert be.step("close the safe").message == "Cannot find Safe to close"
    assert be.step("turn on the desk lamp").message == "Cannot find DeskLamp to turn on"
    assert be.step("turn off the desk lamp").message == "Cannot find DeskLamp to turn off"
    assert be.step("slice the bread").message == "Cannot find Bread to slice"


def test_pick_up_inside_closed_container_names_the_container(kitchen):
    be, _ix = kitchen
    be.step("find a mug")
    r = be.step("pick up the mug")
    assert r.message == "Mug is not visible because it is in Cabinet"
    assert r.category == "dependency" and "closed cabinet" in r.reason
    assert be.step("open the cabinet").success
    assert be.step("pick up the mug").success


def test_pick_up_with_full_hand_and_out_of_reach(kitchen):
    be, _ = kitchen
    steps(be, "find an apple", "pick up the apple")
    assert be.step("pick up the plate").message == "Robot is currently holding Apple"
    be2, _ = backend_for(
        [
            ("counter", "CounterTop", "static"),
            ("sofa", "Sofa", "static"),
            ("ball", "BasketBall", "floor:sofa"),
        ]
    )
    be2.step("find a counter top")
    r = be2.step("pick up the basket ball")  # on the floor elsewhere: no parent receptacle
    assert r.message == "Robot is not holding any object"


def test_put_down_ignores_the_named_object_and_uses_the_last_find(kitchen):
    be, ix = kitchen
    steps(be, "find an apple", "pick up the apple", "find a plate")
    assert be.step("put down the banana").success
    assert be.state.loc[ix["apple"]] == ix["plate"]


def test_put_down_right_after_pick_up_drops_silently(kitchen):
    be, ix = kitchen
    r = steps(be, "find an apple", "pick up the apple", "put down the apple")
    assert r[-1].outcome == "success" and r[-1].message == ""
    assert r[-1].dropped is True and r[-1].put_fallback is None  # no receptacle named: a plain drop
    assert be.state.loc[ix["apple"]] < -9  # on the floor where the agent stands
    assert be.state.held == -1


def test_failed_put_length_rule_long_name_drops_short_name_keeps(kitchen):
    be, ix = kitchen
    # Fridge closed: "Cannot find Fridge" is 18 characters > 16 -> the object is dropped, reported success.
    r = steps(be, "find an apple", "pick up the apple", "find a fridge", "put down the apple")
    assert r[-1].success and r[-1].message == "" and r[-1].dropped
    assert r[-1].put_fallback == "Cannot find Fridge" and "dropped" in r[-1].reason
    assert be.state.held == -1 and be.state.loc[ix["apple"]] != ix["fridge"]
    # Sofa (4 letters): a pan does not fit on a sofa -> "Cannot find Sofa" (16), kept in hand, failed.
    r = steps(be, "find a pan", "pick up the pan", "find a sofa", "put down the pan")
    assert (r[-1].success, r[-1].message) == (False, "Cannot find Sofa")
    assert be.state.held == ix["pan"]
    assert r[-1].category == "affordance" and not r[-1].dropped and r[-1].put_fallback is None


def test_open_keeps_the_put_target_close_resets_it(kitchen):
    be, ix = kitchen
    r = steps(
        be, "find an apple", "pick up the apple", "find a fridge", "open the fridge", "put down the apple"
    )
    assert all(x.success for x in r)
    assert be.state.loc[ix["apple"]] == ix["fridge"]
    r = steps(be, "pick up the apple", "close the fridge", "put down the apple")
    assert r[0].success and r[1].success and r[2].dropped  # cur_receptacle was reset by close


def test_invalid_step_resets_the_put_target_too(kitchen):
    be, _ix = kitchen
    steps(be, "find an apple", "pick up the apple", "find a plate")
    r = be.step("look at the plate")
    assert not r.success and r.category == "invalid" and r.outcome == "invalid"
    assert be.step("put down the apple").dropped


def test_sink_put_goes_to_the_basin(kitchen):
    be, ix = kitchen
    r = steps(be, "find an apple", "pick up the apple", "find a sink", "put down the apple")
    assert r[-1].success and not r[-1].dropped
    assert be.state.loc[ix["apple"]] == ix["basin"]


def test_sink_with_one_basin_fails_when_the_put_fails():
    be, ix = backend_for(
        [
            ("basin", "SinkBasin", "static"),
            ("sink", "Sink", "static@basin"),
            ("counter", "CounterTop", "static"),
            ("ball", "BasketBall", "in:counter"),
        ]
    )
    r = steps(be, "find a basket ball", "pick up the basket ball", "find a sink", "put down the basket ball")
    assert (r[-1].success, r[-1].message) == (False, "Cannot find Sink")
    assert be.state.held == ix["ball"]


def test_sink_with_two_basins_drops_when_the_put_fails():
    be, _ix = backend_for(
        [
            ("basin", "SinkBasin", "static"),
            ("sink", "Sink", "static@basin"),
            ("basin2", "SinkBasin", "static"),
            ("sink2", "Sink", "static@basin2"),
            ("counter", "CounterTop", "static"),
            ("ball", "BasketBall", "in:counter"),
        ]
    )
    r = steps(be, "find a basket ball", "pick up the basket ball", "find a sink", "put down the basket ball")
    assert r[-1].success and r[-1].dropped  # "Putting the object on Sink failed" > 16 characters
    assert be.state.held == -1


def test_open_close_twice_fails_and_close_fridge_cools(kitchen):
    be, ix = kitchen
    assert be.step("find a fridge").success
    assert be.step("open the fridge").success
    r = be.step("open the fridge")
    assert (r.message, r.category) == ("Open action failed", "redundant")
    steps(be, "find an apple", "pick up the apple", "find a fridge", "put down the apple")
    assert be.step("close the fridge").success
    assert be.state.cooled >> ix["apple"] & 1
    assert be.step("close the fridge").message == "Close action failed"
    assert be.step("open the apple").message == "Open action failed"


def test_microwave_heats_only_when_closed_by_default(kitchen):
    be, ix = kitchen
    steps(
        be,
        "find an apple",
        "pick up the apple",
        "find a microwave",
        "open the microwave",
        "put down the apple",
    )
    r = be.step("turn on the microwave")
    assert (r.success, r.message) == (False, "Turn on action failed")
    assert be.state.heated == 0
    assert be.step("close the microwave").success and be.step("turn on the microwave").success
    assert be.state.heated >> ix["apple"] & 1
    assert be.step("turn on the microwave").message == "Turn on action failed"
    assert be.step("turn off the microwave").success
    assert be.step("turn off the microwave").message == "Turn off action failed"


def test_microwave_open_allowed_by_flag():
    be, ix = backend_for(list(KITCHEN), rules="reference:microwave_requires_closed=false")
    steps(
        be,
        "find an apple",
        "pick up the apple",
        "find a microwave",
        "open the microwave",
        "put down the apple",
    )
    assert be.step("turn on the microwave").success
    assert be.state.heated >> ix["apple"] & 1


def test_faucet_cleans_what_is_in_the_basin_not_what_is_held(kitchen):
    be, ix = kitchen
    steps(be, "find an apple", "pick up the apple", "find a sink")
    assert be.step("turn on the faucet").success
    assert not be.state.cleaned >> ix["apple"] & 1  # held under the faucet: not cleaned
    be.step("turn off the faucet")
    steps(be, "find a sink", "put down the apple", "turn on the faucet")
    assert be.state.cleaned >> ix["apple"] & 1


def test_faucet_without_visible_basin_raises_as_the_reference_does():
    be, ix = backend_for(
        [
            ("tub", "BathtubBasin", "static"),
            ("faucet", "Faucet", "static@tub"),
            ("counter", "CounterTop", "static"),
        ]
    )
    be.step("find a bathtub")
    r2 = be.step("turn on the faucet")
    assert r2.outcome == "raised" and r2.raised and r2.category == "exception"
    assert not r2.success and "SinkBasin" in r2.message
    assert be.state.is_on(ix["faucet"])  # the toggle itself happened before ALFRED raised


def test_invalid_text_is_its_own_outcome_and_the_backend_applies_no_loop_rule():
    be, _ = backend_for(list(KITCHEN))
    r = be.step("")
    assert r.outcome == "invalid" and r.raised and not r.success and "Unsupported step" in r.message
    assert r.observation.feedback == "" and r.observation.step_index == 1  # the session sets feedback


def test_slice_replaces_the_object_and_slices_are_preferred(kitchen):
    be, ix = kitchen
    steps(be, "find an apple")
    r = be.step("slice the apple")
    assert r.success
    st = be.state
    assert st.loc[ix["apple"]] == ABSENT
    assert st.loc[ix["s1"]] == ix["counter"] and st.loc[ix["s2"]] == ix["counter"]
    assert be.step("pick up the apple").success
    assert be.state.layout.types[be.state.held] == "AppleSliced"


def test_slice_flag_is_set_even_when_slicing_fails(kitchen):
    be, _ = kitchen
    r = be.step("slice the plate")
    assert r.message == "Slice action failed" and r.category == "affordance"  # a plate
    assert be.state.sliced_pref


def test_slice_knife_rule():
    be, _ = backend_for(list(KITCHEN), rules="reference:slice_requires_knife=true")
    be.step("find an apple")
    r = be.step("slice the apple")
    assert not r.success and "knife" in r.reason
    steps(be, "find a butter knife", "pick up the butter knife", "find an apple")
    assert be.step("slice the apple").success


def test_picking_up_a_movable_receptacle_carries_its_contents(kitchen):
    be, ix = kitchen
    steps(
        be,
        "find an apple",
        "pick up the apple",
        "find a plate",
        "put down the apple",
        "pick up the plate",
        "find a fridge",
        "open the fridge",
        "put down the plate",
    )
    st = be.state
    assert st.loc[ix["plate"]] == ix["fridge"] and st.loc[ix["apple"]] == ix["plate"]
    assert st.held == -1


def test_drop_skill_and_held_state(kitchen):
    be, ix = kitchen
    assert be.step("drop").message == "Robot is not holding any object"
    steps(be, "find an apple", "pick up the apple")
    assert be.state.loc[ix["apple"]] == HELD
    assert be.step("drop").success


@pytest.mark.parametrize("text", ["put down", "pick up the", "find", "open ", "turn on the  "])
def test_degenerate_texts_fail_cleanly(kitchen, text):
    be, _ = kitchen
    r = be.step(text)
    assert not r.success and r.outcome in ("failed", "invalid") and r.message


def test_goal_report_names_the_failed_condition(kitchen):
    be, _ = backend_for(list(KITCHEN), episode=make_episode(obj="Apple", parent="Fridge"))
    rep = be.goal_report()
    assert rep.satisfied is False and rep.failures == ("an apple is in a fridge",)
    assert rep.conditions == (GoalCondition("an apple is in a fridge", False),)
    steps(be, "find an apple", "pick up the apple", "find a fridge", "open the fridge", "put down the apple")
    assert be.goal_report().satisfied and be.goal_satisfied() and be.goal_report().failures == ()
