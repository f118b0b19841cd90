"""Goal conditions per task type as a small algebra (ALFRED ``tasks.py`` semantics, docs/semantics.md §3).

Each :class:`Condition` has a text ``surface()`` and a pure ``verify(state) -> bool``; a :class:`Goal` is
the conjunction the reference counts (success iff every condition holds, on the final state). Object
sets use the reference's **substring** matching on ids (``Knife`` matches ``ButterKnife``, ``Pot`` matches
``Potato``, parent ``Toilet`` matches ``ToiletPaperHanger``); which objects qualify is fixed per object
table, so verification only reads locations and state bits.

The algebra is not tied to the symbolic world: :func:`goal_for` builds a goal over any
:class:`GoalObjects` (ids and capability flags, index-aligned), and conditions read a world only through
:class:`GoalState`. :class:`~votabench.world.state.WorldState` is one; the AI2-THOR plugin's view of THOR
metadata is another, so both backends check one goal definition.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from votabench.wording import a_an
from votabench.world.facts import natural_word as word
from votabench.world.state import PICKUP, RECEPTACLE, TOGGLEABLE, WorldState

if TYPE_CHECKING:
    from votabench.data.models import Episode


class GoalObjects(Protocol):
    """The objects a goal is built over: AI2-THOR-style ids and capability flags, index-aligned."""

    @property
    def ids(self) -> Sequence[str]: ...

    @property
    def flags(self) -> Sequence[int]: ...


class GoalState(Protocol):
    """What goal conditions read from a world; object arguments are indices into its :class:`GoalObjects`."""

    @property
    def held(self) -> int:
        """The held object, or -1."""
        ...

    def exists(self, i: int) -> bool: ...

    def inside(self, p: int, recs: frozenset[int]) -> bool:
        """Whether ``p`` is in one of ``recs`` (the reference: ``p in r.receptacleObjectIds``)."""
        ...

    def marked(self, mark: str, i: int) -> bool:
        """Whether ``i`` is in the sticky ``heated`` / ``cooled`` / ``cleaned`` set."""
        ...

    def is_on(self, i: int) -> bool: ...

    def lamp_visible(self, i: int) -> bool:
        """Whether the lamp ``i`` counts as visible for Examine & Light (SEMANTICS §E.3)."""
        ...


def goal_flags(*, pickupable: bool = False, receptacle: bool = False, toggleable: bool = False) -> int:
    """The capability flags :func:`matching` reads, for an object table built outside the symbolic world."""
    flags = PICKUP if pickupable else 0
    flags |= RECEPTACLE if receptacle else 0
    return flags | (TOGGLEABLE if toggleable else 0)


def matching(layout: GoalObjects, name: str, flag: int) -> tuple[int, ...]:
    """``get_objects_with_name_and_prop``: objects whose id contains ``name`` and that have ``flag``."""
    return tuple(i for i, oid in enumerate(layout.ids) if name in oid and layout.flags[i] & flag)


def inside(state: WorldState, p: int, rs: frozenset[int]) -> bool:
    """Whether ``p`` is in one of ``rs`` (direct containment, or any depth under nested_containment)."""
    return state.inside(p, rs)


class Condition(ABC):
    """One counted goal condition."""

    @abstractmethod
    def surface(self) -> str: ...

    @abstractmethod
    def verify(self, state: GoalState) -> bool: ...


@dataclass(frozen=True)
class InReceptacle(Condition):
    """Some object of ``objs`` is in some receptacle of ``recs``."""

    what: str
    where: str
    objs: tuple[int, ...]
    recs: frozenset[int]

    def surface(self) -> str:
        return f"{a_an(word(self.what))} is in {a_an(word(self.where))}"

    def verify(self, state: GoalState) -> bool:
        return any(state.inside(p, self.recs) for p in self.objs)


@dataclass(frozen=True)
class SliceExists(Condition):
    what: str
    objs: tuple[int, ...]

    def surface(self) -> str:
        return f"{a_an(word(self.what))} exists (it has been sliced)"

    def verify(self, state: GoalState) -> bool:
        return any(state.exists(i) for i in self.objs)


@dataclass(frozen=True)
class Marked(Condition):
    """Some object of ``objs`` is in the sticky heated/cooled/cleaned set."""

    what: str
    mark: str  # "heated" | "cooled" | "cleaned"
    objs: tuple[int, ...]

    def surface(self) -> str:
        return f"{a_an(word(self.what))} is {self.mark}"

    def verify(self, state: GoalState) -> bool:
        return any(state.marked(self.mark, p) for p in self.objs)


@dataclass(frozen=True)
class MarkedAndIn(Condition):
    """One and the same object is marked and in a receptacle of ``recs``."""

    what: str
    mark: str
    where: str
    objs: tuple[int, ...]
    recs: frozenset[int]

    def surface(self) -> str:
        return f"the same {word(self.what)} is {self.mark} and in {a_an(word(self.where))}"

    def verify(self, state: GoalState) -> bool:
        return any(state.marked(self.mark, p) and state.inside(p, self.recs) for p in self.objs)


@dataclass(frozen=True)
class Held(Condition):
    what: str
    objs: frozenset[int]

    def surface(self) -> str:
        return f"{a_an(word(self.what))} is held"

    def verify(self, state: GoalState) -> bool:
        return state.held in self.objs


@dataclass(frozen=True)
class LampOnVisible(Condition):
    what: str
    lamps: tuple[int, ...]

    def surface(self) -> str:
        return f"{a_an(word(self.what))} is on and visible"

    def verify(self, state: GoalState) -> bool:
        return any(state.is_on(i) and state.lamp_visible(i) for i in self.lamps)


@dataclass(frozen=True)
class StackedIn(Condition):
    """Some single movable receptacle m holds some object and sits in a parent receptacle."""

    what: str
    mrecep: str
    where: str
    objs: tuple[int, ...]
    movs: tuple[int, ...]
    recs: frozenset[int]

    def surface(self) -> str:
        return f"one {word(self.mrecep)} holds {a_an(word(self.what))} and is in {a_an(word(self.where))}"

    def verify(self, state: GoalState) -> bool:
        held = state.held
        for m in self.movs:
            if m == held or not state.inside(m, self.recs):  # a held m has no parent (§E.3)
                continue
            only_m = frozenset((m,))
            if any(state.inside(p, only_m) for p in self.objs):
                return True
        return False


@dataclass(frozen=True)
class Goal:
    task_type: str
    conditions: tuple[Condition, ...]

    def verify(self, state: GoalState) -> bool:
        return all(c.verify(state) for c in self.conditions)

    def report(self, state: GoalState) -> list[dict[str, object]]:
        """Per-condition results: ``[{"condition": surface, "ok": bool}, ...]``."""
        return [{"condition": c.surface(), "ok": c.verify(state)} for c in self.conditions]

    def failed(self, state: GoalState) -> list[str]:
        return [c.surface() for c in self.conditions if not c.verify(state)]

    def surface(self) -> str:
        return "; ".join(c.surface() for c in self.conditions)


def goal_for(episode: Episode, layout: GoalObjects) -> Goal:
    """The goal conditions of ``episode`` over the objects of ``layout`` (a symbolic Layout or any table)."""
    g = episode.goal
    target = g.object_target
    what = target
    P = matching(layout, target, PICKUP)
    conds: list[Condition] = []
    tt = episode.task_type
    Rc = frozenset(matching(layout, g.parent, RECEPTACLE)) if g.parent else frozenset()
    parent = g.parent or ""
    if tt == "pick_and_place_simple":
        conds.append(InReceptacle(what, parent, P, Rc))
    elif tt == "look_at_obj_in_light":
        conds.append(Held(what, frozenset(P)))
        conds.append(LampOnVisible(g.toggle or "lamp", matching(layout, g.toggle or "Lamp", TOGGLEABLE)))
    elif tt in (
        "pick_heat_then_place_in_recep",
        "pick_cool_then_place_in_recep",
        "pick_clean_then_place_in_recep",
    ):
        mark = {
            "pick_heat_then_place_in_recep": "heated",
            "pick_cool_then_place_in_recep": "cooled",
            "pick_clean_then_place_in_recep": "cleaned",
        }[tt]
        conds.append(InReceptacle(what, parent, P, Rc))
        conds.append(Marked(what, mark, P))
        conds.append(MarkedAndIn(what, mark, parent, P, Rc))
    elif tt == "pick_and_place_with_movable_recep":
        M = matching(layout, g.mrecep or "", PICKUP)
        conds.append(InReceptacle(what, g.mrecep or "", P, frozenset(M)))
        conds.append(InReceptacle(g.mrecep or "", parent, M, Rc))
        conds.append(StackedIn(what, g.mrecep or "", parent, P, M, Rc))
    else:
        raise ValueError(f"unknown task type {tt!r}")
    if g.sliced:
        conds.append(SliceExists(what, P))
    return Goal(tt, tuple(conds))


class _NoObjects:
    """A table without objects: the goal's conditions without anything that could meet them."""

    ids: Sequence[str] = ()
    flags: Sequence[int] = ()


def condition_count(episode: Episode) -> int:
    """How many goal conditions ``episode`` has (the denominator of its GC): fixed by the task type and
    the ``sliced`` flag alone, so it is known without a world (a crashed episode's record needs it)."""
    return len(goal_for(episode, _NoObjects()).conditions)
