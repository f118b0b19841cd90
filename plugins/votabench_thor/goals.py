"""The core goal algebra (:mod:`votabench.world.goals`) over AI2-THOR metadata.

:class:`ThorGoalView` presents one metadata snapshot through the algebra's two interfaces: as the object
table a goal is built over (:class:`~votabench.world.goals.GoalObjects`: ids, capability flags from
``pickupable`` / ``receptacle`` / ``toggleable``) and as the state its conditions read
(:class:`~votabench.world.goals.GoalState`). The goal is rebuilt per check because THOR's object list
changes (slices appear when an object is cut), exactly as ALFRED re-reads the metadata (§E.3).

What the symbolic world decides with rule flags, THOR's metadata decides here: "in r" is
``objectId in r.receptacleObjectIds`` (whatever containment THOR reports, nested or not), a lamp counts
when ``isToggled and visible``, and heated/cooled/cleaned are ALFRED's sticky id sets (§E.2).
"""

from __future__ import annotations

from collections.abc import Mapping, Set
from typing import TYPE_CHECKING, Any

from votabench.backends.base import GoalCondition, GoalReport
from votabench.world.goals import Goal, goal_flags, goal_for

if TYPE_CHECKING:
    from votabench.data.models import Episode

MARKS = ("heated", "cooled", "cleaned")


class ThorGoalView:
    """One THOR metadata snapshot as the goal algebra's object table and state."""

    def __init__(self, metadata: Mapping[str, Any], marks: Mapping[str, Set[str]]) -> None:
        objs = metadata["objects"]
        self.ids: tuple[str, ...] = tuple(o["objectId"] for o in objs)
        self.flags: tuple[int, ...] = tuple(
            goal_flags(
                pickupable=bool(o.get("pickupable")),
                receptacle=bool(o.get("receptacle")),
                toggleable=bool(o.get("toggleable")),
            )
            for o in objs
        )
        self._contents = tuple(frozenset(o.get("receptacleObjectIds") or ()) for o in objs)
        self._on = tuple(bool(o.get("isToggled")) for o in objs)
        self._visible = tuple(bool(o.get("visible")) for o in objs)
        index = {oid: i for i, oid in enumerate(self.ids)}
        inv = metadata.get("inventoryObjects") or []
        self._held = index.get(inv[0]["objectId"], -1) if inv else -1
        unknown = set(marks) - set(MARKS)
        if unknown:
            raise ValueError(f"unknown sticky sets {sorted(unknown)}; expected {', '.join(MARKS)}")
        self._marks = {m: frozenset(marks.get(m, ())) for m in MARKS}

    # GoalState
    @property
    def held(self) -> int:
        return self._held

    def exists(self, i: int) -> bool:
        return True  # THOR lists only objects that exist (a cut object's slices appear when it is cut)

    def inside(self, p: int, recs: frozenset[int]) -> bool:
        pid = self.ids[p]
        return any(pid in self._contents[r] for r in recs)

    def marked(self, mark: str, i: int) -> bool:
        return self.ids[i] in self._marks[mark]

    def is_on(self, i: int) -> bool:
        return self._on[i]

    def lamp_visible(self, i: int) -> bool:
        return self._visible[i]


def thor_goal(
    episode: Episode, metadata: Mapping[str, Any], marks: Mapping[str, Set[str]]
) -> tuple[Goal, ThorGoalView]:
    """The episode's goal (the same definition the symbolic backend checks) over this metadata."""
    view = ThorGoalView(metadata, marks)
    return goal_for(episode, view), view


def goal_report(episode: Episode, metadata: Mapping[str, Any], marks: Mapping[str, Set[str]]) -> GoalReport:
    """Which goal conditions hold, in the core's one shape (as the symbolic backend reports them)."""
    goal, view = thor_goal(episode, metadata, marks)
    return GoalReport(tuple(GoalCondition(c.surface(), c.verify(view)) for c in goal.conditions))
