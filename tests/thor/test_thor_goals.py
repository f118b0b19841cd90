"""One goal definition for both backends: the core goal algebra evaluated over THOR metadata.

Upstream expert plans run on the symbolic backend and on the plugin over a fake THOR holding the same
initial world; after every step the two goal reports (each condition's surface and result) must agree,
and both must end satisfied. The adapter is also checked on hand-written metadata for ALFRED's
matching rules (§E.1, §E.3).
"""

from __future__ import annotations

import pytest
from thor_scenes import thor_backend
from votabench_thor.goals import ThorGoalView, goal_report, thor_goal

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import get_episode
from votabench.world.goals import InReceptacle, LampOnVisible, StackedIn

# One episode per task type (sliced goals too, two unseen scenes), whose plans pick the same instances
# on both backends (where two instances stand centimetres apart, THOR's distances and the symbolic
# world's places can choose differently: docs/thor.md).
EPISODES = [
    "trial_T20190907_164342_432289#0",  # look_at_obj_in_light, FloorPlan218
    "trial_T20190909_091246_807206#0",  # pick_and_place_simple
    "trial_T20190908_192636_561572#2",  # pick_and_place_with_movable_recep
    "trial_T20190909_011522_113515#0",  # pick_and_place_with_movable_recep, sliced
    "trial_T20190908_052007_212776#0",  # pick_clean_then_place_in_recep
    "trial_T20190907_151802_277016#0",  # pick_clean_then_place_in_recep, sliced
    "trial_T20190910_173916_331859#0",  # pick_cool_then_place_in_recep
    "trial_T20190908_165525_911839#0",  # pick_cool_then_place_in_recep, sliced
    "trial_T20190907_060234_011675#0",  # pick_heat_then_place_in_recep
    "trial_T20190909_115736_122556#0",  # pick_heat_then_place_in_recep, sliced (28 steps)
    "trial_T20190908_044113_026049#0",  # look_at_obj_in_light, unseen FloorPlan219
    "trial_T20190906_191501_563086#1",  # pick_and_place_simple, unseen FloorPlan10
]


@pytest.mark.parametrize("episode_id", EPISODES)
def test_expert_plan_gives_the_same_goal_reports_on_both_backends(episode_id, tmp_path):
    episode = get_episode(episode_id)
    sym = SymbolicBackend()
    sym.reset(episode, seed=0)
    thor, _ = thor_backend(episode, 0, tmp_path)
    thor.reset(episode, seed=0)
    assert thor.goal_report() == sym.goal_report() and not thor.goal_satisfied()
    for step in episode.expert_plan:
        a, b = sym.step(step), thor.step(step)
        assert (b.success, b.message) == (a.success, a.message), step
        assert thor.goal_report() == sym.goal_report(), step
    assert sym.goal_satisfied() and thor.goal_satisfied()


def test_a_plan_that_skips_the_heating_fails_on_both_for_the_same_conditions(tmp_path):
    episode = get_episode("trial_T20190907_060234_011675#0")
    plan = [s for s in episode.expert_plan if s != "turn on the microwave"]
    assert len(plan) == len(episode.expert_plan) - 1
    sym = SymbolicBackend()
    sym.reset(episode, seed=0)
    thor, _ = thor_backend(episode, 0, tmp_path)
    thor.reset(episode, seed=0)
    for step in plan:
        sym.step(step), thor.step(step)
    assert not sym.goal_satisfied() and not thor.goal_satisfied()
    assert thor.goal_report().failures == sym.goal_report().failures
    assert [c for c in thor.goal_report().failures if "heated" in c] == list(thor.goal_report().failures)


def test_the_goal_is_the_core_goal_rebuilt_over_the_current_metadata(tmp_path):
    episode = get_episode("trial_T20190909_115736_122556#0")  # a sliced potato: slices appear later
    thor, _ = thor_backend(episode, 0, tmp_path)
    thor.reset(episode, seed=0)
    goal, view = thor_goal(episode, thor.session.metadata, thor.session.marks.as_dict())
    assert type(goal).__module__ == "votabench.world.goals"
    sym = SymbolicBackend()
    sym.reset(episode, seed=0)
    assert [c.surface() for c in goal.conditions] == [c.surface() for c in sym.goal.conditions]
    assert not [i for i in range(len(view.ids)) if "PotatoSliced" in view.ids[i]]


# -------------------------------------------------------------------------------- the adapter alone
def _o(oid: str, **kw) -> dict:
    return {"objectId": oid, "objectType": oid.split("|")[0], **kw}


def _episode(task_type: str, **goal):
    from dataclasses import replace

    from votabench.data.models import GoalParams

    return replace(
        get_episode("trial_T20190909_091246_807206#0"), task_type=task_type, goal=GoalParams(**goal)
    )


def test_substring_matching_and_direct_containment():
    md = {
        "objects": [
            _o("CounterTop|1", receptacle=True, receptacleObjectIds=["ButterKnife|1", "Plate|1"]),
            _o("Plate|1", receptacle=True, pickupable=True, receptacleObjectIds=["Knife|1"]),
            _o("ButterKnife|1", pickupable=True),
            _o("Knife|1", pickupable=True),
        ]
    }
    ep = _episode("pick_and_place_simple", object="Knife", parent="CounterTop")
    rep = goal_report(ep, md, {})
    assert rep.satisfied  # the butter knife counts as a knife (§E.1)
    md["objects"][0]["receptacleObjectIds"] = ["Plate|1"]  # the knife on the plate: THOR lists it directly
    assert not goal_report(ep, md, {}).satisfied
    md["objects"][0]["receptacleObjectIds"] = ["Plate|1", "Knife|1"]  # a THOR that lists nested contents
    assert goal_report(ep, md, {}).satisfied


def test_sticky_sets_and_the_same_object():
    md = {
        "objects": [
            _o("Fridge|1", receptacle=True, receptacleObjectIds=[]),
            _o("CounterTop|1", receptacle=True, receptacleObjectIds=["Apple|1"]),
            _o("Apple|1", pickupable=True),
            _o("Apple|2", pickupable=True),
        ]
    }
    ep = _episode("pick_cool_then_place_in_recep", object="Apple", parent="CounterTop")
    rep = goal_report(ep, md, {"cooled": {"Apple|2"}})
    assert [c.satisfied for c in rep.conditions] == [True, True, False]  # in, cooled, not the same one
    assert goal_report(ep, md, {"cooled": {"Apple|1"}}).satisfied
    with pytest.raises(ValueError, match="unknown sticky sets"):
        ThorGoalView(md, {"frozen": set()})


def test_movable_receptacle_held_in_hand_has_no_parent():
    objs = [
        _o("DiningTable|1", receptacle=True, receptacleObjectIds=["Bowl|1"]),
        _o("Bowl|1", receptacle=True, pickupable=True, receptacleObjectIds=["Watch|1"]),
        _o("Watch|1", pickupable=True),
    ]
    ep = _episode("pick_and_place_with_movable_recep", object="Watch", mrecep="Bowl", parent="DiningTable")
    assert goal_report(ep, {"objects": objs}, {}).satisfied
    goal, _ = thor_goal(ep, {"objects": objs}, {})
    assert any(isinstance(c, StackedIn) for c in goal.conditions)
    held = {"objects": objs, "inventoryObjects": [{"objectId": "Bowl|1", "objectType": "Bowl"}]}
    rep = goal_report(ep, held, {})
    assert list(rep.failures) == ["one bowl holds a watch and is in a dining table"]


def test_lamp_must_be_on_and_visible_and_the_object_held():
    lamp = _o("DeskLamp|1", toggleable=True, isToggled=True, visible=False)
    objs = [lamp, _o("Book|1", pickupable=True)]
    ep = _episode("look_at_obj_in_light", object="Book", toggle="DeskLamp")
    held = [{"objectId": "Book|1", "objectType": "Book"}]
    assert list(goal_report(ep, {"objects": objs, "inventoryObjects": held}, {}).failures) == [
        "a desk lamp is on and visible"
    ]
    lamp["visible"] = True
    assert goal_report(ep, {"objects": objs, "inventoryObjects": held}, {}).satisfied
    assert not goal_report(ep, {"objects": objs, "inventoryObjects": []}, {}).satisfied
    goal, view = thor_goal(ep, {"objects": objs}, {})
    (lamps,) = [c for c in goal.conditions if isinstance(c, LampOnVisible)]
    assert [view.ids[i] for i in lamps.lamps] == ["DeskLamp|1"]
    assert not any(isinstance(c, InReceptacle) for c in goal.conditions)
