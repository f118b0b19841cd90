"""The world state: flat per-object arrays over a static layout, so a snapshot is a handful of tuple copies.

A :class:`Layout` holds everything that never changes during an episode: the object instances (type,
AI2-THOR-style id, capability flags, home place of static objects), the places the agent can stand at
(one per static receptacle; a sink, its basin and its faucet share one) and the distances between them.
A :class:`WorldState` holds what skills change: where each object is (``loc``), its open/on bits, the
sticky heated/cooled/cleaned sets (int bitmasks over object indices), the agent's place, the held object
and the reference evaluator's ``cur_receptacle`` and ``sliced`` flags.

``loc[i]`` codes: ``>= 0`` the index of the receptacle object ``i`` is directly in/on; :data:`HELD`;
:data:`ABSENT` (a slice not yet cut, or a whole object after slicing); :data:`STATIC` (fixed furniture,
at ``layout.home[i]``); ``FLOOR_BASE - p`` (lying on the floor at place ``p``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from votabench.world import facts

if TYPE_CHECKING:
    from votabench.world.rules import Rules

HELD = -1
ABSENT = -2
STATIC = -3
FLOOR_BASE = -10

# capability flags
PICKUP = 1
RECEPTACLE = 2
OPENABLE = 4
TOGGLEABLE = 8
SLICEABLE = 16
IS_STATIC = 32
IS_SLICE = 64
INHERITED = 128  # 5-part ids: basins and slices (the reference's ``get_inherited`` filter)

# state bits
OPEN = 1
ON = 2


def floor_at(place: int) -> int:
    return FLOOR_BASE - place


@dataclass(frozen=True, slots=True, eq=False)
class Layout:
    """The static part of an episode's world (shared, never copied by snapshots)."""

    scene: int
    types: tuple[str, ...]
    ids: tuple[str, ...]
    flags: tuple[int, ...]
    home: tuple[int, ...]  # place of a static object; -1 for movable ones
    jitter: tuple[float, ...]  # a small per-object distance offset: ties between same-place objects
    slices: dict[int, tuple[int, ...]]  # whole object -> its (pre-allocated) slice objects
    by_name: dict[str, tuple[int, ...]]  # casefolded id prefix -> objects (``apple`` -> apples and slices)
    place_object: tuple[int, ...]  # the static object that names each place
    place_pose: tuple[tuple[float, float], ...]  # the agent's (x, z) at each place; last one = start
    dist: tuple[tuple[float, ...], ...]  # place-to-place distances, start place included
    object_words: tuple[str, ...]  # the prompt's Object List
    start: int  # index of the start place (= number of real places)
    labels: tuple[str, ...] = ()  # natural name per object (``"apple slice"``)
    movables: tuple[int, ...] = ()  # the objects that are not static furniture
    statics_at: tuple[tuple[int, ...], ...] = ()  # static objects per place

    @property
    def n(self) -> int:
        return len(self.types)

    def first_of_type(self, obj_type: str) -> int:
        """The first object of this type in metadata order (the reference's ``Fridge``/``Microwave`` rule)."""
        for i, t in enumerate(self.types):
            if t == obj_type:
                return i
        return -1


class WorldState:
    """The mutable world. Query methods are what skills, goals, describe() and render use."""

    __slots__ = (
        "agent",
        "bits",
        "cleaned",
        "cooled",
        "cur_receptacle",
        "heated",
        "held",
        "last_success",
        "layout",
        "loc",
        "n_steps",
        "place",
        "rules",
        "sliced_pref",
    )

    def __init__(self, layout: Layout, loc: list[int], bits: list[int], rules: Rules) -> None:
        self.layout = layout
        self.rules = rules
        self.loc = loc
        self.bits = bits
        self.heated = 0
        self.cooled = 0
        self.cleaned = 0
        self.agent = layout.start  # the agent's place
        self.place = -1  # the object of the last `find` (what the agent stands at); -1 at the start
        self.held = -1
        self.cur_receptacle: str | None = None  # raw word of the last `find` (reference put-down target)
        self.sliced_pref = False  # set by any `slice` step: find / pick up then prefer slices
        self.last_success: bool | None = None  # outcome of the last step() (the rendered mark); None before
        self.n_steps = 0  # skill steps executed through step() (the backend's count, not the session's)

    # ------------------------------------------------------------------ snapshot
    def snapshot(self) -> tuple[Any, ...]:
        """An exact, independent copy of the mutable part (tuples: nothing aliases later changes)."""
        return (
            tuple(self.loc),
            tuple(self.bits),
            self.heated,
            self.cooled,
            self.cleaned,
            self.agent,
            self.place,
            self.held,
            self.cur_receptacle,
            self.sliced_pref,
            self.last_success,
            self.n_steps,
        )

    def restore(self, snap: tuple[Any, ...]) -> None:
        """Return to a snapshot of this world (the arrays are copied out: the snapshot stays valid)."""
        if len(snap) != 12 or len(snap[0]) != len(self.loc):
            raise ValueError("restore: the snapshot is not one of this world (another episode or layout?)")
        (
            loc,
            bits,
            self.heated,
            self.cooled,
            self.cleaned,
            self.agent,
            self.place,
            self.held,
            self.cur_receptacle,
            self.sliced_pref,
            self.last_success,
            self.n_steps,
        ) = snap
        self.loc = list(loc)
        self.bits = list(bits)

    def copy(self) -> WorldState:
        s = WorldState(self.layout, list(self.loc), list(self.bits), self.rules)
        s.restore(self.snapshot())
        return s

    def key(self) -> tuple[Any, ...]:
        """A hashable key of the world (excluding the step counter): equal keys mean equal worlds."""
        return self.snapshot()[:-2]

    # ------------------------------------------------------------------ queries
    def exists(self, i: int) -> bool:
        return self.loc[i] != ABSENT

    def site(self, i: int) -> int:
        """The place object ``i`` is at (held objects are at the agent's place); -1 if absent."""
        loc = self.loc
        while True:
            where = loc[i]
            if where >= 0:
                i = where
            elif where == STATIC:
                return self.layout.home[i]
            elif where == HELD:
                return self.agent
            elif where <= FLOOR_BASE:
                return FLOOR_BASE - where
            else:
                return -1

    def enclosed(self, i: int) -> bool:
        """Whether ``i`` is inside a closed openable container (directly or through other receptacles)."""
        loc, bits, flags = self.loc, self.bits, self.layout.flags
        where = loc[i]
        while where >= 0:
            if flags[where] & OPENABLE and not bits[where] & OPEN:
                return True
            where = loc[where]
        return False

    def closed_parent(self, i: int) -> int:
        """The innermost closed openable container holding ``i``, or -1."""
        loc, bits, flags = self.loc, self.bits, self.layout.flags
        where = loc[i]
        while where >= 0:
            if flags[where] & OPENABLE and not bits[where] & OPEN:
                return where
            where = loc[where]
        return -1

    def visible(self, i: int) -> bool:
        """Visible and in reach: at the agent's place and not inside a closed container (or held).

        The one visibility rule: skills, goals, the expert, :func:`scene_view` (so ``describe()`` and the
        renderer) all ask this. It equals ``site(i) == agent and not enclosed(i)`` in one walk up the
        containers.
        """
        loc = self.loc
        where = loc[i]
        if where == ABSENT:
            return False
        flags, bits = self.layout.flags, self.bits
        root = i
        while where >= 0:
            if flags[where] & OPENABLE and not bits[where] & OPEN:
                return False
            root, where = where, loc[where]
        if where == STATIC:
            return self.layout.home[root] == self.agent
        # held (with what is in it), or on the floor here; a container that is gone hides its contents
        return where == HELD or where == FLOOR_BASE - self.agent

    def parent(self, i: int) -> int:
        """The receptacle ``i`` is directly in/on, or -1 (held, on the floor, static, absent)."""
        where = self.loc[i]
        return where if where >= 0 else -1

    def contents(self, r: int, nested: bool = False) -> list[int]:
        """The objects in/on receptacle ``r`` (directly, or at any depth when ``nested``)."""
        loc = self.loc
        direct = [i for i, where in enumerate(loc) if where == r]
        if not nested:
            return direct
        out = list(direct)
        k = 0
        while k < len(out):
            out.extend(i for i, where in enumerate(loc) if where == out[k])
            k += 1
        return out

    def ancestors(self, i: int) -> list[int]:
        """The receptacles containing ``i``, innermost first (THOR's ``parentReceptacles``, approximately)."""
        out = []
        where = self.loc[i]
        while where >= 0:
            out.append(where)
            where = self.loc[where]
        return out

    # The goal algebra's reads (``votabench.world.goals.GoalState``): the rule flags decide here what
    # THOR's metadata decides for the AI2-THOR backend.
    def inside(self, p: int, recs: frozenset[int]) -> bool:
        """Whether ``p`` is in one of ``recs``: directly, or at any depth under ``nested_containment``."""
        loc = self.loc
        where = loc[p]
        if where < 0:
            return False
        if where in recs:
            return True
        if self.rules.nested_containment:
            where = loc[where]
            while where >= 0:
                if where in recs:
                    return True
                where = loc[where]
        return False

    def marked(self, mark: str, i: int) -> bool:
        """Whether ``i`` is in the sticky set ``mark`` (``heated`` | ``cooled`` | ``cleaned``)."""
        return bool(getattr(self, mark) >> i & 1)

    def lamp_visible(self, i: int) -> bool:
        """A lamp counts as visible at the agent's place, or anywhere under ``lamp_visibility="room"``."""
        return self.rules.lamp_visibility == "room" or self.visible(i)

    def is_open(self, i: int) -> bool:
        return bool(self.bits[i] & OPEN)

    def is_on(self, i: int) -> bool:
        return bool(self.bits[i] & ON)

    def held_object(self) -> int:
        return self.held

    def visible_objects(self) -> list[int]:
        """Objects the agent sees at its place: the place's static objects, then the movable ones in index
        order (the held object and its contents included)."""
        return list(scene_view(self).visible)

    def place_object(self) -> int:
        """The static object that names the agent's place, or -1 at the start."""
        a = self.agent
        return -1 if a == self.layout.start else self.layout.place_object[a]

    def tags(self, i: int) -> tuple[str, ...]:
        """State words of object ``i``: open/closed, on/off, heated, cooled, cleaned."""
        flags = self.layout.flags[i]
        out: list[str] = []
        if flags & OPENABLE:
            out.append("open" if self.bits[i] & OPEN else "closed")
        if flags & TOGGLEABLE:
            out.append("on" if self.bits[i] & ON else "off")
        bit = 1 << i
        if self.heated & bit:
            out.append("heated")
        if self.cooled & bit:
            out.append("cooled")
        if self.cleaned & bit:
            out.append("cleaned")
        return tuple(out)

    def label(self, i: int) -> str:
        """The natural name of object ``i`` (``"apple slice"``)."""
        labels = self.layout.labels
        return labels[i] if labels else facts.natural_word(self.layout.types[i])

    def type_of(self, i: int) -> str:
        return self.layout.types[i]

    def id_of(self, i: int) -> str:
        return self.layout.ids[i]

    def where(self, i: int) -> str:
        """A short readable location of ``i`` for messages and reports."""
        where = self.loc[i]
        if where >= 0:
            return f"in {self.layout.ids[where]}"
        if where == HELD:
            return "held"
        if where == ABSENT:
            return "absent"
        if where == STATIC:
            return f"static at place {self.layout.home[i]}"
        return f"on the floor at place {FLOOR_BASE - where}"

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, WorldState)
            and other.layout is self.layout
            and other.snapshot() == self.snapshot()
        )

    # Unhashable: equality is by value and the state is mutable. (typeshed types __hash__ as a method.)
    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (
            f"WorldState(scene={self.layout.scene}, n={len(self.loc)}, agent={self.agent}, "
            f"held={self.held}, cur_receptacle={self.cur_receptacle!r})"
        )


@dataclass(frozen=True)
class SceneView:
    """What the agent perceives: its place, the visible objects with contents, the floor, the held object."""

    place: int  # static object naming the place; -1 at the start
    statics: tuple[int, ...]  # static objects at the place (the receptacle, a sink's faucet, ...)
    visible: tuple[int, ...]  # every visible object: the place's statics, then movables in index order
    floor: tuple[int, ...]  # visible objects lying on the floor here
    held: int  # -1 when the hand is empty
    contents: dict[int, tuple[int, ...]]  # visible receptacle -> its visible direct contents


def scene_view(state: WorldState) -> SceneView:
    """The visible part of the world, grouped (for ``describe()``, the renderer and analysis); what is
    visible is :meth:`WorldState.visible`'s decision alone."""
    lay = state.layout
    loc = state.loc
    agent = state.agent
    statics = lay.statics_at[agent] if agent < len(lay.statics_at) else ()
    visible: list[int] = list(statics)
    floor: list[int] = []
    contents: dict[int, list[int]] = {}
    here_floor = FLOOR_BASE - agent
    is_visible = state.visible
    # The rule looks only at what holds an object, so the contents of one receptacle are all visible or
    # all hidden: it is asked once per receptacle.
    shown: dict[int, bool] = {}
    for i in lay.movables:
        where = loc[i]
        if where >= 0:
            show = shown.get(where)
            if show is None:
                show = shown[where] = is_visible(i)
            if show:
                visible.append(i)
                contents.setdefault(where, []).append(i)
        elif where != ABSENT and is_visible(i):  # (skips uncut slices at once)
            visible.append(i)
            if where == here_floor:
                floor.append(i)
    return SceneView(
        state.place_object(),
        tuple(statics),
        tuple(visible),
        tuple(floor),
        state.held,
        {k: tuple(v) for k, v in contents.items()},
    )
