"""The AI2-THOR plugin's skills (SEMANTICS §C.3, §D) against the fake THOR controller's small kitchen.

Every message is the reference's exact text (§D.8); what the skills send to THOR (teleports, the put
retries and their perturbations, the open retries) is checked on the fake's action log, and what they
do on the fake's state (containment, openness, the sticky sets).
"""

from __future__ import annotations

import math

import pytest
from thor_scenes import mini_backend, mini_episode
from votabench_thor.skills import OPEN_RETRY_MOVES, PUT_PERTURBATIONS

from votabench.loop.session import EpisodeSession


@pytest.fixture
def kitchen(tmp_path):
    return mini_backend(tmp_path)


def run(backend, *steps):
    return [backend.step(s) for s in steps]


def obj(backend, prefix):
    """The metadata of the first object whose id starts with ``prefix``."""
    return next(o for o in backend.session.objects() if o["objectId"].startswith(prefix))


def sent(fake, since=0):
    return [a["action"] for a in fake.actions[since:]]


# -------------------------------------------------------------------------------------------- restore
def feedback(r) -> str:
    """The feedback the session shows after this result (the backend builds none)."""
    from votabench.loop.session import step_feedback
    from votabench.world.rules import Rules

    return step_feedback(r, raised=r.raised, previous=None, rules=Rules.resolve("reference"))


def test_reset_restores_the_trial_and_takes_the_object_list_before_the_restore(kitchen):
    backend, fake, _ = kitchen
    names = sent(fake)
    assert names[:2] == ["reset", "Initialize"]  # ThorEnv.reset, then restore_scene (§B.1)
    assert names[2:] == [
        "Initialize",
        "SetStateOfAllObjects",
        "SetStateOfAllObjects",
        "SetObjectPoses",
        "GetReachablePositions",
        "TeleportFull",
    ]
    assert obj(backend, "Egg")["parentReceptacles"] == ["Fridge|+02.00|+00.90|+00.00"]
    assert obj(backend, "Tomato")["parentReceptacles"][0].startswith("Plate|")
    assert obj(backend, "Apple")["isDirty"]  # dirty_and_empty
    obs = backend.reset(mini_episode())  # words from the reset event's object names, sorted (§B.2)
    assert obs.object_words == (
        "apple",
        "box",
        "cabinet",
        "counter top",
        "egg",
        "faucet",
        "fridge",
        "garbage can",
        "knife",
        "microwave",
        "plate",
        "sink",
        "tomato",
    )
    assert backend.session.reachable and all(p["y"] == 0.9 for p in backend.session.reachable)


# ----------------------------------------------------------------------------------------------- find
def test_find_teleports_in_front_of_the_fridge_facing_it(kitchen):
    backend, fake, _ = kitchen
    start = len(fake.actions)
    (r,) = run(backend, "find a fridge")
    assert r.success and r.message == "" and feedback(r) == "success "
    (tp,) = [a for a in fake.actions[start:] if a["action"] == "TeleportFull"]
    assert tp["y"] == 0.9
    dx, dz = 2.0 - tp["x"], 0.0 - tp["z"]
    assert tp["rotation"] == pytest.approx(math.degrees(math.atan2(dx, dz)) % 360)
    pitch = math.degrees(math.atan2(0.9 + 0.75 - 0.9, math.hypot(dx, dz)))
    assert tp["horizon"] == pytest.approx(0.9 * pitch)
    # the door test: the fridge's rotation (180) and the agent's heading differ by 70-110 degrees
    assert 70 < abs((tp["rotation"] - 180 + 180) % 360 - 180) < 110
    assert obj(backend, "Fridge")["visible"]


def test_find_does_not_move_when_the_target_is_visible_and_close(kitchen):
    backend, fake, _ = kitchen
    run(backend, "find a counter top")
    start = len(fake.actions)
    (r,) = run(backend, "find an apple")
    assert r.success and "TeleportFull" not in sent(fake, start)


def test_find_unknown_object_and_cannot_move(kitchen):
    backend, fake, _ = kitchen
    (r,) = run(backend, "find a banana")
    assert (r.success, r.message, feedback(r)) == (
        False,
        "Cannot find Banana",
        "failed because Cannot find Banana",
    )
    assert r.category == "unknown_object"
    # `find` strips only "find a ", "find an " and "find " (§C.3): "the" stays part of the name
    assert run(backend, "find the fridge")[0].message == "Cannot find TheFridge"
    fake.blocked = set(fake.scenes["FloorPlan1"].reachable)  # something now stands on every position
    start = len(fake.actions)
    (r,) = run(backend, "find a fridge")
    assert r.message == "Cannot move to Fridge" and r.category == "simulator"
    assert "not a reachable position" in r.reason
    assert 10 <= sent(fake, start).count("TeleportFull") <= 20  # the door test skips some of the 20


# -------------------------------------------------------------------------------------------- pick up
def test_pick_up_messages(kitchen):
    backend, fake, _ = kitchen
    run(backend, "find a fridge")
    start = len(fake.actions)
    (r,) = run(backend, "pick up the egg")
    assert r.message == "Egg is not visible because it is in Fridge"
    assert sent(fake, start) == ["PickupObject"]  # attempted anyway (§D.2)
    r1, r2, r3 = run(backend, "open the fridge", "pick up the egg", "pick up the fridge")
    assert r1.success and r2.success and obj(backend, "Egg")["isPickedUp"]
    assert r3.message == "Cannot find Fridge to pick up" and r3.category == "affordance"
    run(backend, "find a counter top")
    (r,) = run(backend, "pick up the apple")
    assert r.message == "Robot is currently holding Egg" and r.category == "dependency"
    (r,) = run(backend, "pick up the banana")
    assert r.message == "Cannot find Banana to pick up" and r.category == "unknown_object"


def test_pick_up_something_out_of_reach_on_the_floor(kitchen):
    backend, _, _ = kitchen
    run(backend, "find a counter top", "pick up the knife", "drop")
    assert obj(backend, "Knife")["parentReceptacles"] is None  # on the floor
    run(backend, "find a fridge")
    (r,) = run(backend, "pick up the knife")
    assert r.message == "Robot is not holding any object"  # THOR refused; no receptacle to name
    assert "not visible" in r.reason


# ------------------------------------------------------------------------------------------- put down
def test_put_down_into_the_last_found_receptacle_keeps_it_through_open(kitchen):
    backend, _, _ = kitchen
    rs = run(
        backend,
        "find a counter top",
        "pick up the apple",
        "find a fridge",
        "open the fridge",
        "put down the X",  # the named object is ignored: the held one goes in
    )
    assert all(r.success for r in rs) and not rs[-1].dropped
    assert "Apple|+00.00|+00.90|+02.00" in obj(backend, "Fridge")["receptacleObjectIds"]


def test_put_down_without_a_find_right_before_drops_where_the_agent_stands(kitchen):
    backend, _, _ = kitchen
    rs = run(backend, "find a counter top", "pick up the apple", "put down the apple")
    assert rs[-1].success and rs[-1].dropped
    apple = obj(backend, "Apple")
    assert apple["parentReceptacles"] is None and apple["position"]["y"] == 0.0


def test_failed_put_with_a_long_name_is_dropped_and_reported_as_success(kitchen):
    backend, fake, _ = kitchen
    run(backend, "find a counter top", "pick up the apple", "find a fridge")
    start = len(fake.actions)
    (r,) = run(backend, "put down the apple")  # the fridge is closed: THOR rejects every PutObject
    assert (r.success, r.message, feedback(r)) == (True, "", "success ")
    assert r.dropped and "is closed" in r.reason
    # 2 x 7 x 2 retries: one fridge, no 5-part instance, so one PutObject per perturbation in round 1
    # and none in round 2 (it excludes the fridge just tried); the perturbations come before each.
    expected: list[str] = []
    for moves in PUT_PERTURBATIONS:
        expected += [m["action"] for m in moves] + ["PutObject"]
    assert sent(fake, start) == [*expected, "DropHandObject"]
    assert any(a.get("x") == 40 for a in fake.actions if a["action"] == "RotateHand")
    assert obj(backend, "Apple")["parentReceptacles"] is None and not obj(backend, "Apple")["isPickedUp"]


def test_failed_put_with_a_short_name_keeps_the_object_in_hand(kitchen):
    backend, _, _ = kitchen
    run(backend, "find a counter top", "pick up the apple", "find a box")
    (r,) = run(backend, "put down the apple")  # the box is closed; "Cannot find Box" has <= 16 characters
    assert (r.success, r.message) == (False, "Cannot find Box")
    assert obj(backend, "Apple")["isPickedUp"]


def test_without_the_drop_fallback_a_failed_put_fails(tmp_path):
    backend, _, _ = mini_backend(tmp_path, rules="reference:drop_fallback=false")
    run(backend, "find a counter top", "pick up the apple", "find a fridge")
    (r,) = run(backend, "put down the apple")
    assert (r.success, r.message) == (False, "Cannot find Fridge") and obj(backend, "Apple")["isPickedUp"]


def test_put_after_a_failed_find_names_the_missing_receptacle(kitchen):
    backend, _, _ = kitchen
    run(backend, "find a counter top", "pick up the apple")
    r1, r2 = run(backend, "find a cup", "put down the apple")  # no cup: "Cannot find Cup" (15 characters)
    assert r1.message == "Cannot find Cup" and (r2.success, r2.message) == (False, "Cannot find Cup")
    r1, r2 = run(backend, "find a banana", "put down the apple")  # 18 characters: dropped, "success"
    assert r2.success and r2.dropped


def test_put_into_the_sink_goes_to_its_basin(kitchen):
    backend, _, _ = kitchen
    rs = run(backend, "find a counter top", "pick up the apple", "find a sink", "put down the apple")
    assert all(r.success for r in rs) and not rs[-1].dropped
    assert obj(backend, "Apple")["parentReceptacles"] == ["Sink|+00.00|+00.90|-02.00|SinkBasin"]


def test_a_failing_put_into_a_one_basin_sink_keeps_the_object(tmp_path):
    """§D.3: the second round excludes the basin tried last, so its last lookup of a 5-part instance
    finds none and the message is ``Cannot find Sink`` (16 characters: no drop)."""
    backend, fake, _ = mini_backend(tmp_path, fits=lambda held, recep: False)  # no room anywhere
    run(backend, "find a counter top", "pick up the apple", "find a sink")
    start = len(fake.actions)
    (r,) = run(backend, "put down the apple")
    assert (r.success, r.message) == (False, "Cannot find Sink") and obj(backend, "Apple")["isPickedUp"]
    targets = [a["receptacleObjectId"] for a in fake.actions[start:] if a["action"] == "PutObject"]
    basin = "Sink|+00.00|+00.90|-02.00|SinkBasin"
    assert targets[:2] == ["Sink|+00.00|+00.90|-02.00", basin] and targets[14:] == [targets[0]] * 7
    assert len(targets) == 21


def test_put_with_an_empty_hand(kitchen):
    backend, _, _ = kitchen
    run(backend, "find a fridge", "open the fridge")
    (r,) = run(backend, "put down the apple")
    assert (r.success, r.message) == (False, "Robot is not holding any object")
    assert r.category == "dependency"


# ----------------------------------------------------------------------------------------- open/close
def test_open_close_messages_and_retries(kitchen):
    backend, fake, _ = kitchen
    assert run(backend, "open the banana")[0].message == "Cannot find Banana to open"
    assert run(backend, "close the banana")[0].message == "Cannot find Banana to close"
    run(backend, "find a fridge")
    assert run(backend, "open the fridge")[0].success and obj(backend, "Fridge")["isOpen"]
    start = len(fake.actions)
    (r,) = run(backend, "open the fridge")  # already open: THOR refuses all 4 tries
    assert r.message == "Open action failed" and "already open" in r.reason
    expected: list[str] = []
    for moves in OPEN_RETRY_MOVES:
        expected += ["OpenObject", *moves]
    assert sent(fake, start) == expected
    assert run(backend, "close the fridge")[0].success
    assert run(backend, "close the fridge")[0].message == "Close action failed"
    assert run(backend, "open the egg")[0].message == "Open action failed"  # not openable


def test_closing_the_fridge_cools_what_is_inside(kitchen):
    backend, _, _ = kitchen
    run(
        backend,
        "find a counter top",
        "pick up the apple",
        "find a fridge",
        "open the fridge",
        "put down the apple",
    )
    assert backend.session.marks.cooled == set()
    run(backend, "close the fridge")
    assert backend.session.marks.cooled == {"Egg|+02.00|+00.90|+00.00", "Apple|+00.00|+00.90|+02.00"}


# --------------------------------------------------------------------------------------------- toggle
def test_microwave_heats_its_contents_when_turned_on(kitchen):
    backend, _, _ = kitchen
    steps = (
        "find a counter top",
        "pick up the apple",
        "find a microwave",
        "open the microwave",
        "put down the apple",
    )
    assert all(r.success for r in run(backend, *steps))
    (r,) = run(backend, "turn on the microwave")  # open: the fake's THOR refuses (§D.5)
    assert r.message == "Turn on action failed" and backend.session.marks.heated == set()
    rs = run(
        backend,
        "close the microwave",
        "turn on the microwave",
        "turn on the microwave",
        "turn off the microwave",
    )
    assert [r.message for r in rs] == ["", "", "Turn on action failed", ""]
    assert backend.session.marks.heated == {"Apple|+00.00|+00.90|+02.00"}
    assert run(backend, "turn off the microwave")[0].message == "Turn off action failed"
    (r,) = run(backend, "turn on the apple")
    assert r.message == "Cannot find Apple to turn on" and r.category == "affordance"
    assert run(backend, "turn off the banana")[0].message == "Cannot find Banana to turn off"


def test_faucet_cleans_the_basin_contents_and_washes_them(kitchen):
    backend, fake, _ = kitchen
    run(
        backend,
        "find a counter top",
        "pick up the apple",
        "find a sink",
        "put down the apple",
        "find a faucet",
    )
    start = len(fake.actions)
    (r,) = run(backend, "turn on the faucet")
    assert r.success and backend.session.marks.cleaned == {"Apple|+00.00|+00.90|+02.00"}
    assert sent(fake, start) == ["ToggleObjectOn", "Pass", "CleanObject"]  # ALFRED's check_clean
    assert not obj(backend, "Apple")["isDirty"]


def test_faucet_without_a_visible_basin_is_the_reference_exception(tmp_path):
    backend, _, episode = mini_backend(tmp_path, basin=False)
    (r,) = run(backend, "turn on the faucet")  # not in view from the start: THOR refuses first
    assert r.message == "Turn on action failed" and not r.raised
    run(backend, "find a faucet")
    (r,) = run(backend, "turn on the faucet")
    assert r.message == "No closest SinkBasin found!" and r.raised
    assert obj(backend, "Faucet")["isToggled"] and backend.session.marks.cleaned == set()
    # the session repeats the previous feedback after the reference's exception (§B.3)
    session = EpisodeSession(backend, episode)
    session.reset()
    session.step("find a faucet")
    out = session.step("turn on the faucet")
    assert out.record.feedback == "success " and out.record.message == "No closest SinkBasin found!"


# ---------------------------------------------------------------------------------------------- slice
def test_slice_without_a_knife_and_the_slice_preference(kitchen):
    backend, _, _ = kitchen
    run(backend, "find a counter top")
    (r,) = run(backend, "slice the apple")  # VoTa does not check for a knife (§D.6)
    assert r.success
    slices = sorted(o["objectId"] for o in backend.session.objects() if o["objectType"] == "AppleSliced")
    assert slices == [f"Apple|+00.00|+00.90|+02.00|AppleSliced_{k}" for k in (1, 2, 3)]
    (r,) = run(backend, "slice the apple")  # the nearest Apple-named object is now a slice
    assert r.message == "Slice action failed"
    run(backend, "pick up the apple")
    assert backend.session.held()["objectType"] == "AppleSliced"
    assert run(backend, "slice the banana")[0].message == "Cannot find Banana to slice"


def test_the_knife_rule_is_checked_before_thor(tmp_path):
    backend, fake, _ = mini_backend(tmp_path, rules="reference:slice_requires_knife=true")
    run(backend, "find a counter top")
    start = len(fake.actions)
    (r,) = run(backend, "slice the tomato")
    assert r.message == "Slice action failed" and r.reason == "slicing needs a knife in hand"
    assert "SliceObject" not in sent(fake, start)
    assert all(r.success for r in run(backend, "pick up the knife", "slice the tomato"))


def test_a_thor_that_needs_a_knife_refuses(tmp_path):
    backend, _, _ = mini_backend(tmp_path, slice_requires_knife=True)
    run(backend, "find a counter top")
    (r,) = run(backend, "slice the apple")
    assert r.message == "Slice action failed" and "knife" in r.reason
    assert all(r.success for r in run(backend, "pick up the knife", "slice the apple"))


# ---------------------------------------------------------------------------------- dispatch and state
def test_unsupported_steps_are_the_reference_assertion(kitchen):
    backend, _, _ = kitchen
    run(backend, "find a counter top")
    (r,) = run(backend, "dance with the apple")
    assert r.message.startswith("Unsupported step 'dance with the apple'")
    assert r.category == "invalid" and r.raised
    (r,) = run(backend, "put down the apple")  # the invalid step reset cur_receptacle: put down drops
    assert r.message == "Robot is not holding any object"


def test_first_step_exception_and_observations(tmp_path):
    backend, _, _ = mini_backend(tmp_path)
    (r,) = run(backend, "")
    assert r.raised and r.outcome == "invalid" and r.observation.step_index == 1
    image_backend, _, _ = mini_backend(tmp_path / "img")
    image_backend.observation_mode = "both"
    r = image_backend.step("find a counter top")
    assert r.observation.image is not None and r.observation.image.size == (30, 30)
    assert r.observation.visible_text.startswith("Holding: nothing. Visible: ")
    assert "CounterTop" in r.observation.visible_text


def test_snapshot_restore_replays_the_episode(kitchen):
    backend, _, _ = kitchen
    run(backend, "find a counter top", "pick up the apple")
    snap = backend.snapshot()
    run(backend, "find a fridge", "open the fridge", "put down the apple", "close the fridge")
    assert backend.session.marks.cooled
    backend.restore(snap)
    assert backend.session.held()["objectType"] == "Apple" and not backend.session.marks.cooled
    assert not obj(backend, "Fridge")["isOpen"]


def test_close_stops_the_controller(kitchen):
    backend, fake, _ = kitchen
    backend.close()
    assert fake.stopped and not backend.session.started
