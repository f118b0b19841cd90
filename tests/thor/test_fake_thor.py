"""The fake THOR controller the plugin's tests rely on is itself consistent: one containment relation
seen from both sides, the held object out of every receptacle, visibility within reach, and the
restore semantics of ``SetObjectPoses``."""

from __future__ import annotations

import random

from fake_thor import FakeController
from thor_scenes import mini_backend, mini_kitchen

from votabench.world.skills import SKILLS

WORDS = (
    "apple",
    "knife",
    "plate",
    "tomato",
    "box",
    "egg",
    "fridge",
    "microwave",
    "counter top",
    "sink",
    "faucet",
)


def check(md: dict) -> None:
    by_id = {o["objectId"]: o for o in md["objects"]}
    held = {o["objectId"] for o in md["inventoryObjects"]}
    for o in md["objects"]:
        parents = o["parentReceptacles"] or []
        if parents:
            assert o["objectId"] in by_id[parents[0]]["receptacleObjectIds"]
        for c in o["receptacleObjectIds"] or ():
            assert by_id[c]["parentReceptacles"][0] == o["objectId"]
        assert o["isPickedUp"] == (o["objectId"] in held)
        if o["objectId"] in held:
            assert not parents and o["visible"]
        elif o["visible"] and not any(p in held for p in parents):
            assert o["distance"] <= 1.5
            assert not any(by_id[p]["openable"] and not by_id[p]["isOpen"] for p in parents)


def test_random_skills_keep_the_fake_consistent(tmp_path):
    rng = random.Random(0)
    backend, fake, _ = mini_backend(tmp_path)
    check(fake.last_event.metadata)
    for _ in range(300):
        backend.step(f"{rng.choice(SKILLS)} {rng.choice(WORDS)}")
        check(fake.last_event.metadata)


def test_set_object_poses_removes_unlisted_objects_and_settles_the_rest():
    scene, poses = mini_kitchen()
    fake = FakeController({scene.name: scene})
    fake.reset(scene.name)
    md = fake.step(
        {"action": "SetObjectPoses", "objectPoses": [p for p in poses if "Egg" not in p["objectName"]]}
    )
    types = {o["objectType"] for o in md.metadata["objects"]}
    assert "Egg" not in types and {"Apple", "Plate", "Tomato", "CounterTop"} <= types
    tomato = next(o for o in md.metadata["objects"] if o["objectType"] == "Tomato")
    assert tomato["parentReceptacles"][0].startswith("Plate|")
    assert fake.step({"action": "Fly"}).metadata["errorMessage"] == "Invalid action: Fly"


def test_picking_up_a_plate_carries_what_is_on_it(tmp_path):
    backend, fake, _ = mini_backend(tmp_path)
    assert all(r.success for r in (backend.step("find a counter top"), backend.step("pick up the plate")))
    md = fake.last_event.metadata
    plate = next(o for o in md["objects"] if o["objectType"] == "Plate")
    tomato = next(o for o in md["objects"] if o["objectType"] == "Tomato")
    assert plate["isPickedUp"] and tomato["parentReceptacles"] == [plate["objectId"]]
    assert tomato["position"] == {**plate["position"], "y": tomato["position"]["y"]}
