"""The goal algebra builds over any object table and reads any world through ``GoalState``: the
AI2-THOR plugin relies on it to check the same goals over THOR metadata."""

from __future__ import annotations

from dataclasses import dataclass, field

from world_helpers import make_episode

from votabench.world.goals import goal_flags, goal_for


@dataclass
class Table:
    """A world without WorldState: ids, flags, one containment relation, a held object."""

    ids: tuple[str, ...]
    flags: tuple[int, ...]
    contents: dict[int, set[int]] = field(default_factory=dict)
    held: int = -1

    def exists(self, i: int) -> bool:
        return True

    def inside(self, p: int, recs: frozenset[int]) -> bool:
        return any(p in self.contents.get(r, ()) for r in recs)

    def marked(self, mark: str, i: int) -> bool:
        return False

    def is_on(self, i: int) -> bool:
        return False

    def lamp_visible(self, i: int) -> bool:
        return False


def test_a_stack_goal_over_a_plain_table():
    pick, rec = goal_flags(pickupable=True), goal_flags(receptacle=True)
    both = goal_flags(pickupable=True, receptacle=True)
    t = Table(("DiningTable|1", "Bowl|1", "Watch|1", "Pot|1"), (rec, both, pick, both))
    goal = goal_for(
        make_episode("pick_and_place_with_movable_recep", obj="Watch", mrecep="Bowl", parent="DiningTable"), t
    )
    assert [c.surface() for c in goal.conditions] == [
        "a watch is in a bowl",
        "a bowl is in a dining table",
        "one bowl holds a watch and is in a dining table",
    ]
    assert not goal.verify(t)
    t.contents = {0: {1}, 1: {2}}
    assert goal.verify(t) and goal.failed(t) == []
    t.held = 1  # a held bowl stands in nothing (§E.3)
    assert goal.failed(t) == ["one bowl holds a watch and is in a dining table"]


def test_goal_flags_are_the_ones_matching_reads():
    t = Table(("Potato|1", "Pot|1"), (goal_flags(pickupable=True), goal_flags(toggleable=True)))
    goal = goal_for(make_episode(obj="Pot", parent="Pot"), t)  # "Pot" matches "Potato": substring (§E.1)
    (cond,) = goal.conditions
    assert cond.objs == (0,) and cond.recs == frozenset()
