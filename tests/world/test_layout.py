"""Initial layouts: deterministic across processes, solvable, and consistent with the upstream plans."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import get_episode, load_episodes, load_scene
from votabench.world import facts
from votabench.world.layout import build_world
from votabench.world.layout_file import world_from_dict, world_to_dict
from votabench.world.rules import Rules
from votabench.world.state import OPEN, OPENABLE

# Episodes whose layouts the goal guard and the plunger/floor rules decide (redraws must be as stable).
GUARDED = (
    "trial_T20190909_091246_807206#0",
    "trial_T20190907_054459_336922#3",
    "trial_T20190909_031040_889814#0",
)
_PRINT_WORLDS = (
    f"GUARDED = {GUARDED!r}\n"
    + """
import json, sys
from votabench.data import get_episode, load_episodes, load_scene
from votabench.world.layout import build_world
from votabench.world.layout_file import world_to_dict
from votabench.world.rules import Rules
eps = load_episodes("seen")[::60] + load_episodes("train")[::3000] + [get_episode(i) for i in GUARDED]
out = [world_to_dict(build_world(e, load_scene(e.scene), s, Rules())) for e in eps for s in (0, 7)]
json.dump(out, sys.stdout, sort_keys=True)
"""
)


def test_layouts_are_identical_across_processes_and_hash_seeds():
    dumps = []
    for hash_seed in ("0", "12345"):
        env = dict(os.environ, PYTHONHASHSEED=hash_seed)
        res = subprocess.run(
            [sys.executable, "-c", _PRINT_WORLDS],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
            check=True,
        )
        dumps.append(res.stdout)
    eps = load_episodes("seen")[::60] + load_episodes("train")[::3000] + [get_episode(i) for i in GUARDED]
    here = json.dumps(
        [world_to_dict(build_world(e, load_scene(e.scene), s, Rules())) for e in eps for s in (0, 7)],
        sort_keys=True,
    )
    assert dumps[0] == dumps[1] == here


def test_seeds_give_different_layouts():
    e = load_episodes("train")[5]
    a = world_to_dict(build_world(e, load_scene(e.scene), 0, Rules()))
    b = world_to_dict(build_world(e, load_scene(e.scene), 1, Rules()))
    assert a["objects"] != b["objects"]


def test_goal_objects_always_exist_and_fit():
    for e in load_episodes("train")[::97] + load_episodes("unseen")[::13]:
        w = build_world(e, load_scene(e.scene), 3, Rules())
        types = set(w.layout.types)
        g = e.goal
        assert g.object in types, e.id
        if g.parent:
            assert g.parent in types, e.id
        if g.mrecep:
            assert g.mrecep in types, e.id
        if g.toggle:
            assert g.toggle in types, e.id
        if g.sliced:
            assert types & facts.KNIVES, e.id
        for i, where in enumerate(w.loc):  # every object in a receptacle is allowed there (or is a lamp)
            if where >= 0 and w.layout.types[i] not in ("DeskLamp",):
                assert facts.fits(w.layout.types[i], w.layout.types[where]) or w.layout.types[where] in (
                    "Box",
                    "Cup",
                    "Mug",
                    "Bowl",
                    "Plate",
                    "Pan",
                    "Pot",
                ), (e.id, w.layout.ids[i], w.layout.ids[where])


def test_plan_rules_laptop_closed_first_starts_open_and_agent_starts_by_it():
    e = next(e for e in load_episodes("seen") if e.expert_plan[0] == "close the laptop")
    w = build_world(e, load_scene(e.scene), 0, Rules())
    laptop = w.layout.types.index("Laptop")
    assert w.bits[laptop] & OPEN
    st = w.new_state(Rules())
    assert st.visible(laptop)


def test_plan_rules_found_after_opening_starts_inside():
    e = get_episode("trial_T20190909_115736_122556#0")  # find fridge, open fridge, find potato, slice
    w = build_world(e, load_scene(e.scene), 0, Rules())
    potato = w.layout.types.index("Potato")
    assert w.layout.types[w.loc[potato]] == "Fridge"
    # and picked-up-right-after-find objects start reachable (not inside a closed container)
    knife = w.layout.types.index("ButterKnife")
    st = w.new_state(Rules())
    assert not st.enclosed(knife)


def test_free_rules_ignore_the_plan():
    e = get_episode("trial_T20190909_115736_122556#0")
    worlds = {s: build_world(e, load_scene(e.scene), s, Rules(initial_state="free")) for s in range(6)}
    where = {worlds[s].layout.types[worlds[s].loc[worlds[s].layout.types.index("Potato")]] for s in worlds}
    assert len(where) > 1  # sampled freely, not always the fridge


def test_static_containers_start_closed():
    e = load_episodes("seen")[0]
    w = build_world(e, load_scene(e.scene), 0, Rules(initial_state="free"))
    for i, t in enumerate(w.layout.types):
        if w.layout.flags[i] & OPENABLE and t in ("Fridge", "Microwave", "Cabinet", "Drawer", "Safe"):
            assert not w.bits[i] & OPEN


def test_layout_file_round_trip_pins_the_world(tmp_path):
    e = load_episodes("unseen")[3]
    be = SymbolicBackend()
    be.reset(e, 2)
    d = be.layout_dict()
    p = tmp_path / "layout.json"
    p.write_text(json.dumps(d))
    be2 = SymbolicBackend(layout=p)
    be2.reset(e, 99)  # the seed is ignored: the file pins the world
    assert be2.state.snapshot() == be.state.snapshot()
    assert world_to_dict(world_from_dict(d)) == d
    for s in e.expert_plan:
        be2.step(s)
    assert be2.goal_satisfied()


def test_malformed_layout_file_is_a_clear_error(tmp_path):
    import pytest

    from votabench.errors import DataIntegrityError

    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(DataIntegrityError, match="not JSON"):
        SymbolicBackend(layout=p)
    with pytest.raises(DataIntegrityError, match="malformed"):
        world_from_dict({"format": 1, "objects": [{"id": "x"}]})


def test_plan_rule_p5_a_box_put_into_without_opening_starts_open():
    e = next(
        e
        for e in load_episodes("seen") + load_episodes("unseen")
        if e.goal.mrecep == "Box" and "open the box" not in e.expert_plan
    )
    for seed in (0, 1, 2):
        w = build_world(e, load_scene(e.scene), seed, Rules())
        box = w.layout.types.index("Box")
        assert w.bits[box] & OPEN, (e.id, seed)


def test_plan_rule_p6_an_untouched_target_starts_in_the_movable_receptacle():
    e = get_episode("trial_T20190907_054459_336922#3")  # find a cup, pick up the cup, find a sink, put down
    assert not any("spoon" in s for s in e.expert_plan)
    w = build_world(e, load_scene(e.scene), 0, Rules())
    spoon = w.layout.types.index("Spoon")
    assert w.layout.types[w.loc[spoon]] == "Cup"


def test_plan_rule_p4_a_lamp_turned_on_starts_off():
    for e in [e for e in load_episodes("unseen") if e.goal.toggle][:20]:
        w = build_world(e, load_scene(e.scene), 0, Rules())
        for i, t in enumerate(w.layout.types):
            if t == e.goal.toggle:
                assert not w.bits[i] & 2, e.id  # off, so that `turn on` succeeds as it did in THOR


def test_description_hints_name_the_receptacle_after_the_object():
    from votabench.world.hints import description_hints

    e = get_episode("trial_T20190909_115736_122556#0")  # "take the knife from the counter top"
    assert description_hints(e, "ButterKnife") == ("CounterTop",)
    w = build_world(e, load_scene(e.scene), 0, Rules())
    knife = w.layout.types.index("ButterKnife")
    assert w.layout.types[w.loc[knife]] == "CounterTop"


def test_a_pinned_layout_keeps_the_held_object():
    e = load_episodes("seen")[4]
    be = SymbolicBackend()
    be.reset(e, 0)
    for s in e.expert_plan[:2]:  # find X, pick up X
        be.step(s)
    held = be.state.held
    assert held >= 0
    be2 = SymbolicBackend(layout=be.layout_dict())
    be2.reset(e, 0)
    assert be2.state.held == held and be2.state.loc == be.state.loc
    for s in e.expert_plan[2:]:
        be2.step(s)
    assert be2.goal_satisfied()


def test_layout_file_errors_are_one_line_naming_the_field():
    import pytest

    from votabench.errors import DataIntegrityError

    base = {"format": 1, "scene": 1, "places": [], "start": 0, "agent": 0}
    obj = {"id": "a", "type": "Apple"}
    cases = [
        ({"format": 2}, "unsupported layout format 2 (expected 1)"),
        ({**base, "scene": "x", "objects": []}, "scene must be an integer, got 'x'"),
        ({**base, "objects": [{**obj}]}, "objects.0.where is required"),
        ({**base, "objects": [{**obj, "where": "floating"}]}, "object a: bad 'where' 'floating'"),
        ({**base, "objects": [{**obj, "where": {"in": "zz"}}]}, "object a: 'in' names no object 'zz'"),
        ({**base, "objects": [{**obj, "where": "held"}] * 2}, "duplicate object ids"),
        ({**base, "places": [{"x": 0, "z": 0, "object": "b"}], "objects": []}, "place 0: 'object' names no"),
    ]
    for d, message in cases:
        with pytest.raises(DataIntegrityError) as e:
            world_from_dict(d)
        assert str(e.value).startswith(f"layout file is malformed: {message}"), str(e.value)
        assert "\n" not in str(e.value)
