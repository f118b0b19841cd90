"""Start states: no goal holds at reset (rules G1-G2), and every upstream plan step executes (plungers)."""

from __future__ import annotations

import pytest
from world_helpers import backend_for, make_episode

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import get_episode, load_episodes, load_scene
from votabench.loop.fidelity import replay_episode
from votabench.world.goal_guard import GoalGuard, settle
from votabench.world.layout import build_world
from votabench.world.rules import Rules
from votabench.world.state import FLOOR_BASE


@pytest.fixture(scope="module")
def backend() -> SymbolicBackend:
    return SymbolicBackend(observation="none")


@pytest.mark.parametrize("rules", ["reference", "free"])
def test_no_valid_episode_starts_with_its_goal_met(rules):
    # Before G1, 121 valid episode-seeds started satisfied (118 Pick & Place, 3 Stack & Place).
    be = SymbolicBackend(rules=rules, observation="none")
    met = []
    for e in load_episodes("seen") + load_episodes("unseen"):
        for seed in (0, 1, 2):
            be.reset(e, seed)
            if be.goal_satisfied():
                met.append((e.id, seed))
    assert not met


def test_no_train_episode_starts_with_its_goal_met(backend):
    train = load_episodes("train")
    # Every Pick & Place / Stack & Place train episode (the only goals that could hold at the start;
    # about 5,000) under seed 0, every other one under seed 1 too, and a sample of the rest.
    risky = [e for e in train if e.task_type.startswith("pick_and_place")]
    cases = [(e, 0) for e in risky] + [(e, 1) for e in risky[::2]] + [(e, 0) for e in train[::50]]
    met = []
    for e, seed in cases:
        backend.reset(e, seed)
        if backend.goal_satisfied():
            met.append((e.id, seed))
    assert len(risky) > 3000 and not met


def test_done_at_once_fails_where_the_vase_used_to_start_on_the_coffee_table(backend):
    e = get_episode("trial_T20190909_091246_807206#0")  # Pick & Place: a vase on a coffee table
    backend.reset(e, 0)
    st = backend.state
    assert not backend.goal_satisfied()
    vase = st.layout.types.index("Vase")
    assert st.layout.types[st.loc[vase]] != "CoffeeTable"
    assert backend.goal_report().failures == ("a vase is in a coffee table",)
    r = replay_episode(backend, e, 0)  # and the plan still reaches the goal, every step succeeding
    assert r["success"] and not r["failed_steps"] and not r["goal_at_reset"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_done_at_once_never_succeeds_through_the_session(seed):
    # End to end, as the runner drives it: the first output is `done`. These episode-seeds used to
    # start with their goal met (vase, Stack & Place cup, plunger).
    from votabench.loop.session import EpisodeSession

    be = SymbolicBackend(observation="none")
    for eid in (
        "trial_T20190909_091246_807206#0",
        "trial_T20190907_054459_336922#3",
        "trial_T20190909_031040_889814#0",
    ):
        session = EpisodeSession(be, get_episode(eid), seed)
        session.reset()
        assert session.step("done").finished
        assert not session.success, (eid, seed)


def test_stack_target_holder_stays_out_of_the_goal_receptacle(backend):
    e = get_episode("trial_T20190907_054459_336922#3")  # the spoon starts in the cup (P6); goal: sink
    for seed in (0, 1, 2):
        backend.reset(e, seed)
        st = backend.state
        cup = st.layout.types.index("Cup")
        spoon = st.layout.types.index("Spoon")
        assert st.loc[spoon] == cup  # P6 still holds
        assert st.layout.types[st.loc[cup]] not in ("SinkBasin", "Sink")
        assert not backend.goal_satisfied()


def test_the_guard_only_changes_layouts_that_met_their_goal():
    # G1 redraws only a placement that lands in a goal receptacle: with the guard switched off, every
    # layout whose goal does not hold is identical, and the vase one (which did) differs.
    import votabench.world.layout as layout_mod
    from votabench.world.goals import goal_for
    from votabench.world.layout_file import world_to_dict

    class Off(GoalGuard):
        def avoid(self, types, loc, i):  # type: ignore[override]
            return frozenset()

    vase = get_episode("trial_T20190909_091246_807206#0")
    eps = [*[e for e in load_episodes("seen") if e.task_type == "pick_and_place_simple"][:40], vase]
    on = {e.id: build_world(e, load_scene(e.scene), 0, Rules()) for e in eps}
    mp = pytest.MonkeyPatch()
    mp.setattr(layout_mod, "GoalGuard", Off)
    mp.setattr(layout_mod, "settle", lambda goal, state: False)
    try:
        off = {e.id: build_world(e, load_scene(e.scene), 0, Rules()) for e in eps}
    finally:
        mp.undo()
    same = changed = 0
    for e in eps:
        w = off[e.id]
        if goal_for(e, w.layout).verify(w.new_state(Rules())):
            changed += 1
            assert world_to_dict(on[e.id]) != world_to_dict(w), e.id
        else:
            same += 1
            assert world_to_dict(on[e.id]) == world_to_dict(w), e.id
    assert changed >= 1 and same >= 30


PLUNGER_EPISODES = [
    "trial_T20190906_200341_074379#1",
    "trial_T20190908_021510_064551#0",
    "trial_T20190908_021537_611374#1",
    "trial_T20190908_062908_529599#2",
    "trial_T20190909_031040_889814#0",
]


@pytest.mark.parametrize("eid", PLUNGER_EPISODES)
def test_plunger_plans_execute_every_step(backend, eid):
    # ALFRED lets a plunger only into cabinets and carts; it used to start inside the cabinet that the
    # plan opens later (so `pick up the plunger` failed and the goal held from the start).
    e = get_episode(eid)
    for seed in (0, 1, 2):
        backend.reset(e, seed)
        st = backend.state
        plunger = st.layout.types.index("Plunger")
        assert st.loc[plunger] <= FLOOR_BASE  # on the floor ...
        place = FLOOR_BASE - st.loc[plunger]
        toilets = [i for i, t in enumerate(st.layout.types) if t == "Toilet"]
        if toilets:  # ... by the toilet, as THOR stands it
            assert place in {st.layout.home[i] for i in toilets}
        r = replay_episode(backend, e, seed)
        assert r["success"] and not r["goal_at_reset"], (eid, seed)
        assert not r["failed_steps"], (eid, seed, r["failed_steps"])


def test_settle_moves_what_makes_the_goal_hold_to_the_floor_at_its_place():
    # G2, the last resort: a pinned world whose apple starts on the goal's counter top.
    ep = make_episode(obj="Apple", parent="CounterTop")
    be, ix = backend_for(
        [
            ("counter", "CounterTop", "static"),
            ("table", "DiningTable", "static"),
            ("apple", "Apple", "in:counter"),
        ],
        episode=ep,
    )
    st = be.state
    assert be.goal_satisfied()
    assert settle(be.goal, st)
    assert not be.goal_satisfied()
    assert st.loc[ix["apple"]] == FLOOR_BASE - st.layout.home[ix["counter"]]
    assert not settle(be.goal, st)  # nothing left to move


def test_settle_moves_the_stack_holder_not_the_target():
    ep = make_episode("pick_and_place_with_movable_recep", obj="Spoon", mrecep="Cup", parent="SinkBasin")
    be, ix = backend_for(
        [
            ("basin", "SinkBasin", "static"),
            ("counter", "CounterTop", "static"),
            ("cup", "Cup", "in:basin"),
            ("spoon", "Spoon", "in:cup"),
        ],
        episode=ep,
    )
    st = be.state
    assert be.goal_satisfied()
    settle(be.goal, st)
    assert not be.goal_satisfied()
    assert st.loc[ix["spoon"]] == ix["cup"] and st.loc[ix["cup"]] <= FLOOR_BASE


def test_build_world_falls_back_to_settle_when_placement_misses():
    # With G1 switched off, the vase lands on the coffee table again; G2 still hands out a start
    # state where the goal does not hold and the plan still replays step by step.
    import votabench.world.layout as layout_mod
    from votabench.world.layout_file import world_to_dict

    class Off(GoalGuard):
        def avoid(self, types, loc, i):  # type: ignore[override]
            return frozenset()

    e = get_episode("trial_T20190909_091246_807206#0")
    mp = pytest.MonkeyPatch()
    mp.setattr(layout_mod, "GoalGuard", Off)
    try:
        w = build_world(e, load_scene(e.scene), 0, Rules())
    finally:
        mp.undo()
    be = SymbolicBackend(observation="none")
    be.reset(e, 0, layout=world_to_dict(w))
    assert not be.goal_satisfied()
    vase = be.state.layout.types.index("Vase")
    assert be.state.loc[vase] <= FLOOR_BASE  # moved to the floor by the coffee table
    for step in e.expert_plan:
        assert be.step(step).success, step
    assert be.goal_satisfied()


def test_floor_lamps_stand_by_furniture_not_where_the_agent_happens_to_be(backend):
    # P2 used to discard floor placements, so a floor lamp started at the agent's place of the moment.
    from votabench.world import facts

    eps = [e for e in load_episodes("seen") + load_episodes("unseen") if e.goal.toggle == "FloorLamp"]
    assert eps
    for e in eps[:60]:
        backend.reset(e, 0)
        st = backend.state
        lay = st.layout
        lamp = lay.types.index("FloorLamp")
        assert st.loc[lamp] <= FLOOR_BASE, e.id
        near = lay.types[lay.place_object[st.site(lamp)]]
        assert near in facts.FLOOR_LAMP_NEAR, (e.id, near)
