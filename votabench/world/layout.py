"""Initial layouts: the scene's objects placed in compatible receptacles, per (episode, seed),
deterministically.

The data give per scene only object *types* and the static receptacle instances with the agent's
interaction poses; where things start is synthesised here (docs/semantics.md §4, §7):

* Every static receptacle instance is a *place*. A sink basin, its sink and its faucet share one place
  (likewise a bathtub). Static receptacles a scene lists as a type but without an instance (garbage cans,
  stove burners, coffee machines, ...) get synthetic instances near a seeded anchor, the same for every
  episode of the scene.
* Each pickupable type of the scene gets one instance, or two with probability 0.3 (types the upstream
  plan mentions get exactly one: the plan cannot say where a second one was). It goes to a compatible
  receptacle (ALFRED's table), chosen by receptacle *type* first so drawers do not swallow everything.
  Desk lamps stand on desks/dressers/side tables; floor lamps on the floor by a sofa, bed or table.
* The goal's objects always exist (target, movable receptacle, parent receptacle, lamp, a knife for
  sliced goals, a faucet by a sink for cleaning): the episode is solvable.
* The goal never holds at the start (:mod:`~votabench.world.goal_guard`, rules G1-G2): a Pick & Place
  target is kept out of the goal's receptacles, as ALFRED's task sampler does.

For valid episodes under ``Rules.initial_state == "plan"`` the layout is made to agree with what the
upstream expert plan reveals about the recorded start state (docs/semantics.md lists the rules).
The plan is dry-run through the real skills; the objects it mentions are placed lazily, at their first
mention, by these rules:

* **P1** found right after ``find R, open R`` (R still open) and fitting R → starts inside R;
* **P2** otherwise found (then picked up, sliced, put into, ...) → starts reachable: in/on a compatible
  receptacle that is not a closed container;
* **P3** acted on before any ``find`` → the agent starts at its place (``close the laptop`` first);
* **P4** the first open/close/turn on/turn off of an instance fixes its initial state to the one that
  makes the step valid (closed before open, open before close: a laptop; off before turn on: a lamp).

(P5 and P6 are in :func:`build_world` and :mod:`~votabench.world.planfit`; docs/semantics.md lists all.)

The plan itself is never stored in the world and never shown to a policy. Train episodes (no plan) and
``initial_state="free"`` sample freely.

Randomness: ``random.Random`` seeded from ``sha256(f"{episode.id}:{seed}")``; every iteration is over
sorted or list order, never over sets or ``hash()``: the same world on every machine and process.
"""

from __future__ import annotations

import hashlib
import math
import random
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING, Any

from votabench.world import facts
from votabench.world.goal_guard import GoalGuard, settle
from votabench.world.state import (
    ABSENT,
    FLOOR_BASE,
    HELD,
    INHERITED,
    IS_SLICE,
    IS_STATIC,
    ON,
    OPEN,
    OPENABLE,
    PICKUP,
    RECEPTACLE,
    SLICEABLE,
    STATIC,
    TOGGLEABLE,
    Layout,
    WorldState,
    floor_at,
)

if TYPE_CHECKING:
    from votabench.data.models import Episode, Scene
    from votabench.world.rules import Rules

LAYOUT_FORMAT = 1
_NON_PICKUP_MOVABLES = ("DeskLamp", "FloorLamp")
_KITCHEN_ANCHORS = ("CounterTop",)


def stable_rng(*parts: object) -> random.Random:
    """A Random seeded from sha256 of the parts: independent of PYTHONHASHSEED and of the process."""
    digest = hashlib.sha256(":".join(map(str, parts)).encode()).digest()
    return random.Random(int.from_bytes(digest[:8], "big"))


def type_flags(obj_type: str, static: bool, obj_id: str) -> int:
    f = 0
    if not static and obj_type in facts.PICKUPABLE:
        f |= PICKUP
    if obj_type in facts.RECEPTACLES:
        f |= RECEPTACLE
    if obj_type in facts.OPENABLE:
        f |= OPENABLE
    if obj_type in facts.TOGGLEABLE:
        f |= TOGGLEABLE
    if obj_type in facts.SLICEABLE:
        f |= SLICEABLE
    if static:
        f |= IS_STATIC
    if obj_type in facts.SLICED_TO_PARENT:
        f |= IS_SLICE
    if obj_id.count("|") == 4:
        f |= INHERITED
    return f


def _coords(obj_id: str) -> tuple[float, float, float] | None:
    parts = obj_id.split("|")
    try:
        return float(parts[1]), float(parts[2]), float(parts[3])
    except (IndexError, ValueError):
        return None


def _make_id(obj_type: str, x: float, y: float, z: float) -> str:
    return f"{obj_type}|{x:+06.2f}|{y:+06.2f}|{z:+06.2f}"


# ---------------------------------------------------------------------------------------------- scene
@dataclass
class _Builder:
    """Growing arrays of objects and places; frozen into a Layout at the end."""

    types: list[str]
    ids: list[str]
    flags: list[int]
    home: list[int]
    loc: list[int]
    bits: list[int]
    place_object: list[int]
    place_pose: list[tuple[float, float]]
    n_base: int = 0  # places that belong to the scene (the rest are the episode's)

    @classmethod
    def empty(cls) -> _Builder:
        return cls([], [], [], [], [], [], [], [])

    def copy(self) -> _Builder:
        fields = [f for f in self.__dataclass_fields__ if f != "n_base"]
        return _Builder(*(list(getattr(self, f)) for f in fields), n_base=self.n_base)

    def add_object(
        self, obj_type: str, obj_id: str, *, static: bool, home: int = -1, loc: int = ABSENT
    ) -> int:
        self.types.append(obj_type)
        self.ids.append(obj_id)
        self.flags.append(type_flags(obj_type, static, obj_id))
        self.home.append(home)
        self.loc.append(STATIC if static else loc)
        self.bits.append(0)
        return len(self.types) - 1

    def add_place(self, pose: tuple[float, float]) -> int:
        self.place_object.append(-1)
        self.place_pose.append(pose)
        return len(self.place_pose) - 1

    def add_static(
        self, obj_type: str, obj_id: str, pose: tuple[float, float], place: int | None = None
    ) -> int:
        """A static object at ``place``, or at a new place with ``pose`` that it names."""
        new = place is None
        p = self.add_place(pose) if place is None else place
        i = self.add_object(obj_type, obj_id, static=True, home=p)
        if new:
            self.place_object[p] = i
        return i

    def instances(self, obj_type: str) -> list[int]:
        return [i for i, t in enumerate(self.types) if t == obj_type]

    def position(self, i: int) -> tuple[float, float, float]:
        c = _coords(self.ids[i])
        if c is not None:
            return c
        x, z = self.place_pose[self.home[i]] if self.home[i] >= 0 else (0.0, 0.0)
        return x, 0.9, z


def _add_basin(
    b: _Builder, basin_type: str, basin_id: str, pose: tuple[float, float], with_faucet: bool
) -> int:
    """A basin at a new place, with its sink/bathtub (and faucet) at the same place; returns the basin."""
    basin = b.add_static(basin_type, basin_id, pose)
    place = b.home[basin]
    parent_type = facts.BASIN_PARENT[basin_type]
    parent_id = (
        basin_id.rsplit("|", 1)[0] if basin_id.count("|") == 4 else basin_id.replace(basin_type, parent_type)
    )
    b.add_static(parent_type, parent_id, pose, place)
    if with_faucet:
        x, y, z = b.position(basin)
        b.add_static("Faucet", _make_id("Faucet", x, y + 0.15, z + 0.25), pose, place)
    return basin


_SCENE_BASES: dict[tuple[int, int, int], _Builder] = {}


def _scene_base(scene: Scene) -> _Builder:
    """The static objects and places of a scene (identical for all its episodes), cached by scene."""
    # Keyed by number and sizes, not by the Scene itself: hashing a whole Scene costs more than a build.
    key = (scene.number, len(scene.receptacles), len(scene.object_types))
    base = _SCENE_BASES.get(key)
    if base is None:
        base = _SCENE_BASES[key] = _build_scene_base(scene)
    return base


def _build_scene_base(scene: Scene) -> _Builder:
    rng = stable_rng("scene", scene.number)
    b = _Builder.empty()
    types = set(scene.object_types)
    has_faucet = "Faucet" in types
    for r in sorted(scene.receptacles, key=lambda r: r.id):
        pose = (r.x, r.z)
        if r.type in facts.BASIN_PARENT:
            _add_basin(b, r.type, r.id, pose, has_faucet)
        else:
            b.add_static(r.type, r.id, pose)
    # Basins the layout file lacks but the type list names.
    for basin, parent in sorted(facts.BASIN_PARENT.items()):
        if (basin in types or parent in types) and not b.instances(basin):
            _synth_static(b, rng, basin, scene, with_faucet=has_faucet)
    for t in sorted(facts.SYNTHESISED_STATICS):
        if t in types and not b.instances(t):
            for _ in range(4 if t == "StoveBurner" else 1):
                _synth_static(b, rng, t, scene)
    b.n_base = len(b.place_pose)
    return b


def _synth_static(
    b: _Builder, rng: random.Random, obj_type: str, scene: Scene, with_faucet: bool = True
) -> int:
    """A static instance near a seeded anchor place (a counter top for kitchen appliances)."""
    anchors = [i for i in range(len(b.types)) if b.flags[i] & IS_STATIC and b.place_object[b.home[i]] == i]
    kitchen = [i for i in anchors if b.types[i] in _KITCHEN_ANCHORS]
    pool = (
        kitchen
        if kitchen and obj_type in ("StoveBurner", "CoffeeMachine", "Toaster", "Microwave")
        else anchors
    )
    if pool:
        a = pool[rng.randrange(len(pool))]
        ax, az = b.place_pose[b.home[a]]
        x, y, z = b.position(a)
    else:
        ax, az, x, y, z = 0.0, 0.0, 0.0, 0.9, 0.0
    dx, dz = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6)
    pose = (round(ax + dx, 2), round(az + dz, 2))
    oid = _make_id(obj_type, x + dx, y, z + dz)
    while oid in b.ids:  # two burners never share an id
        dx += 0.25
        oid = _make_id(obj_type, x + dx, y, z + dz)
    if obj_type in facts.BASIN_PARENT:  # THOR names a basin after its parent: Sink|x|y|z|SinkBasin
        parent_id = _make_id(facts.BASIN_PARENT[obj_type], x + dx, y, z + dz)
        return _add_basin(b, obj_type, f"{parent_id}|{obj_type}", pose, with_faucet)
    return b.add_static(obj_type, oid, pose)


# ---------------------------------------------------------------------------------------------- build
@dataclass(frozen=True)
class InitialWorld:
    """A frozen initial state: the layout plus the initial per-object arrays and agent place."""

    layout: Layout
    loc: tuple[int, ...]
    bits: tuple[int, ...]
    agent: int

    def new_state(self, rules: Rules) -> WorldState:
        s = WorldState(self.layout, list(self.loc), list(self.bits), rules)
        s.agent = self.agent
        if HELD in self.loc:  # a pinned layout may start with something in hand
            s.held = self.loc.index(HELD)
        return s


def build_world(episode: Episode, scene: Scene, seed: int, rules: Rules) -> InitialWorld:
    """The initial world of ``episode`` under ``seed`` (pure: same inputs, same world)."""
    rng = stable_rng(episode.id, seed)
    b = _scene_base(scene).copy()
    goal = episode.goal
    use_plan = rules.initial_state == "plan" and bool(episode.expert_plan)
    mentioned = _plan_names(episode.expert_plan) if use_plan else set()

    _ensure_goal_statics(b, rng, episode, scene)
    hosts = _Hosts(b)
    guard = GoalGuard(episode, b.ids, b.flags)  # G1: every static exists by now
    movable = sorted(
        {t for t in scene.object_types if t in facts.PICKUPABLE} | _goal_movables(episode, scene)
    )
    lamps = [t for t in _NON_PICKUP_MOVABLES if t in scene.object_types or t == goal.toggle]
    slices: dict[int, tuple[int, ...]] = {}
    lazy: list[int] = []
    for t in movable + lamps:
        is_mentioned = t.casefold() in mentioned
        count = 1 if (is_mentioned or t in lamps or rng.random() >= 0.3) else 2
        for _ in range(count):
            i = b.add_object(t, "", static=False)
            if t in facts.SLICEABLE:
                st = facts.PARENT_TO_SLICED[t]
                made = []
                for _k in range(facts.N_SLICES):
                    j = b.add_object(st, "", static=False)
                    b.flags[j] |= INHERITED
                    made.append(j)
                slices[i] = tuple(made)
            if is_mentioned:
                lazy.append(i)
            else:
                _place_free_into(b.loc, b, rng, i, hosts, guard.avoid(b.types, b.loc, i))
    if use_plan and goal.mrecep and goal.object.casefold() not in mentioned:
        # P6: the plan moves the movable receptacle but never the object: the object starts in it.
        movs = [i for i in lazy if b.types[i] == goal.mrecep]
        objs = [i for i in b.instances(goal.object) if not b.flags[i] & IS_SLICE]
        if movs and objs:
            b.loc[objs[0]] = movs[0]
    start = b.add_place(_start_pose(b, rng))
    jitter = [rng.random() * 0.004 for _ in b.types]
    _initial_bits(b, rng, b.bits)
    loc, bits, agent = list(b.loc), list(b.bits), start
    # Instance lookup reads only id prefixes, which placeholder ids already have: one Layout serves the
    # dry run, then gets the final ids.
    words = facts.prompt_object_words(scene.object_types)
    layout = _layout(b, _provisional_ids(b, slices), slices, scene.number, words, start, jitter)
    if lazy:
        from votabench.world.planfit import fit_plan  # the dry run needs the skills

        hints = {t: description_hints(episode, t) for t in sorted({b.types[i] for i in lazy})}
        loc, bits, agent = fit_plan(
            layout, loc, bits, agent, lazy, episode.expert_plan, rules, rng, hosts.reachable, hints, guard
        )
    for i in lazy:
        if loc[i] == ABSENT:  # mentioned, but the dry run never reached it
            _place_free_into(loc, b, rng, i, hosts, guard.avoid(b.types, loc, i))
    if guard.active:  # G2: the finished start state, checked with the goal checker itself
        from votabench.world.goals import goal_for

        s = WorldState(layout, loc, bits, rules)
        s.agent = agent
        settle(goal_for(episode, layout), s)
    ids = _final_ids(b, loc, slices, start, rng)
    return InitialWorld(replace(layout, ids=tuple(ids)), tuple(loc), tuple(bits), agent)


def _provisional_ids(b: _Builder, slices: dict[int, tuple[int, ...]]) -> list[str]:
    """Ids with the right prefixes (all that instance lookup reads) before positions are known."""
    ids = [oid or f"{t}|tmp{i}|0|0" for i, (t, oid) in enumerate(zip(b.types, b.ids, strict=True))]
    for whole, pieces in slices.items():
        for k, j in enumerate(pieces, 1):
            ids[j] = f"{ids[whole]}|{b.types[j]}_{k}"
    return ids


def _final_ids(
    b: _Builder, loc: list[int], slices: dict[int, tuple[int, ...]], start: int, rng: random.Random
) -> list[str]:
    """THOR-style ids whose coordinates follow where each object starts (near its static host)."""
    ids = list(b.ids)
    taken = set(ids)
    host_pos: dict[int, tuple[float, float, float]] = {}
    uniform = rng.uniform
    for i in range(len(ids)):
        if ids[i] or b.flags[i] & IS_SLICE:
            continue
        host = _static_host(b, loc, i)
        if host >= 0:
            pos = host_pos.get(host)
            if pos is None:
                pos = host_pos[host] = b.position(host)
            x, y, z = pos
        else:
            x, z = b.place_pose[_floor_place(loc, i, start)]
            y = 0.0
        oid = _make_id(b.types[i], x + uniform(-0.3, 0.3), y + uniform(0.0, 0.1), z + uniform(-0.3, 0.3))
        while oid in taken:
            oid = _make_id(b.types[i], x + uniform(-0.6, 0.6), y, z + uniform(-0.6, 0.6))
        ids[i] = oid
        taken.add(oid)
    for whole, pieces in slices.items():
        for k, j in enumerate(pieces, 1):
            ids[j] = f"{ids[whole]}|{b.types[j]}_{k}"
    return ids


# Receptacle words of the human step descriptions ("take the knife from the counter top"), longest first.
_PLACE_WORDS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("counter top", ("CounterTop",)),
    ("countertop", ("CounterTop",)),
    ("kitchen island", ("CounterTop",)),
    ("dining table", ("DiningTable",)),
    ("kitchen table", ("DiningTable",)),
    ("coffee table", ("CoffeeTable",)),
    ("side table", ("SideTable",)),
    ("end table", ("SideTable",)),
    ("night stand", ("SideTable",)),
    ("nightstand", ("SideTable",)),
    ("tv stand", ("TVStand",)),
    ("arm chair", ("ArmChair",)),
    ("armchair", ("ArmChair",)),
    ("coffee maker", ("CoffeeMachine",)),
    ("coffee machine", ("CoffeeMachine",)),
    ("refrigerator", ("Fridge",)),
    ("garbage", ("GarbageCan",)),
    ("trash", ("GarbageCan",)),
    ("counter", ("CounterTop",)),
    ("island", ("CounterTop",)),
    ("table", ("DiningTable", "CoffeeTable", "SideTable", "Desk")),
    ("shelf", ("Shelf",)),
    ("shelves", ("Shelf",)),
    ("cabinet", ("Cabinet",)),
    ("cupboard", ("Cabinet",)),
    ("drawer", ("Drawer",)),
    ("fridge", ("Fridge",)),
    ("microwave", ("Microwave",)),
    ("sink", ("SinkBasin",)),
    ("tub", ("BathtubBasin",)),
    ("desk", ("Desk",)),
    ("dresser", ("Dresser",)),
    ("bed", ("Bed",)),
    ("sofa", ("Sofa",)),
    ("couch", ("Sofa",)),
    ("chair", ("ArmChair",)),
    ("toilet", ("Toilet",)),
    ("stove", ("StoveBurner",)),
    ("burner", ("StoveBurner",)),
    ("safe", ("Safe",)),
    ("ottoman", ("Ottoman",)),
    ("cart", ("Cart",)),
)
_PLACE_RE = re.compile(r"\b(" + "|".join(re.escape(w) for w, _ in _PLACE_WORDS) + r")\b")
_PLACE_TYPES = dict(_PLACE_WORDS)


def description_hints(episode: Episode, obj_type: str) -> tuple[str, ...]:
    """Receptacle types the human step descriptions name after the object ("the knife on the counter").

    Only a hint for rule P2: it narrows where a reachable object starts when the scene has such a
    receptacle; the plan rules decide everything else.
    """
    word = facts.step_word(obj_type).lower()
    keys = {word, word.split()[-1]}
    for desc in episode.step_descriptions:
        text = desc.lower()
        for key in keys:
            m = re.search(r"\b" + re.escape(key) + r"\b", text)
            if m:
                found = _PLACE_RE.findall(text, m.end())
                if found:
                    return _PLACE_TYPES[found[0]]
    return ()


def _plan_names(plan: tuple[str, ...]) -> set[str]:
    from votabench.world.skills import parse_step

    out = set()
    for step in plan:
        parsed = parse_step(step)
        if parsed is not None and parsed.name:
            out.add(parsed.name.casefold())
            out.add(facts.SLICED_TO_PARENT.get(parsed.name, parsed.name).casefold())
    return out


def _goal_movables(episode: Episode, scene: Scene) -> set[str]:
    g = episode.goal
    need = {g.object}
    if g.mrecep:
        need.add(g.mrecep)
    if g.sliced and not ({"Knife", "ButterKnife"} & set(scene.object_types)):
        need.add("Knife")
    return {t for t in need if t in facts.PICKUPABLE}


def _ensure_goal_statics(b: _Builder, rng: random.Random, episode: Episode, scene: Scene) -> None:
    """Static receptacles and appliances the goal needs but the scene data lack."""
    g = episode.goal
    need: list[str] = []
    if g.parent and g.parent not in facts.PICKUPABLE:
        need.append(g.parent)
    need.extend(
        {
            "pick_heat_then_place_in_recep": ["Microwave"],
            "pick_cool_then_place_in_recep": ["Fridge"],
            "pick_clean_then_place_in_recep": ["SinkBasin"],
        }.get(episode.task_type, [])
    )
    for t in need:
        if not b.instances(t):
            _synth_static(b, rng, t, scene)
    if episode.task_type == "pick_clean_then_place_in_recep":
        basins = b.instances("SinkBasin")
        faucet_places = {b.home[i] for i in b.instances("Faucet")}
        if basins and b.home[basins[0]] not in faucet_places:
            x, y, z = b.position(basins[0])
            p = b.home[basins[0]]
            b.add_static("Faucet", _make_id("Faucet", x, y + 0.15, z + 0.25), b.place_pose[p], p)


def _free_hosts(b: _Builder) -> list[int]:
    return [i for i in range(len(b.types)) if b.flags[i] & IS_STATIC and b.flags[i] & RECEPTACLE]


def _reachable_hosts(b: _Builder) -> list[int]:
    return [i for i in _free_hosts(b) if not b.flags[i] & OPENABLE]


class _Hosts:
    """The static receptacles of a world, grouped once per build (host choice is the sampler's hot loop)."""

    def __init__(self, b: _Builder) -> None:
        self.free = _free_hosts(b)
        self.reachable = _reachable_hosts(b)
        by_type: dict[str, list[int]] = {}
        for h in self.free:
            by_type.setdefault(b.types[h], []).append(h)
        self.by_type = by_type
        self.types = sorted(by_type)


def _choose_host(
    rng: random.Random, obj_type: str, hosts: _Hosts, avoid: frozenset[int] = frozenset()
) -> int:
    """A compatible host: a receptacle type first (uniformly), then one of its instances."""
    ok = facts.FITS_IN.get(obj_type, frozenset())
    by_type = hosts.by_type
    if avoid:
        by_type = {t: [h for h in by_type[t] if h not in avoid] for t in hosts.types if t in ok}
        types = [t for t in hosts.types if t in ok and by_type[t]]
    else:
        types = [t for t in hosts.types if t in ok]
    if not types:
        return -1
    pool = by_type[types[rng.randrange(len(types))]]
    return pool[rng.randrange(len(pool))]


def floor_spot(rng: random.Random, obj_type: str, statics: list[int], types: Sequence[str]) -> int:
    """The place where an object no reachable receptacle takes stands on the floor (a plunger by the
    toilet), among ``statics``' places; -1 if the scene has nothing it stands near."""
    near = facts.FLOOR_STANDING_NEAR.get(obj_type, ())
    pool = [h for h in statics if types[h] in near]
    return pool[rng.randrange(len(pool))] if pool else -1


def _place_free_into(
    loc: list[int],
    b: _Builder,
    rng: random.Random,
    i: int,
    hosts: _Hosts,
    avoid: frozenset[int] = frozenset(),
) -> None:
    t = b.types[i]
    if t == "DeskLamp":
        pool = [h for h in hosts.free if b.types[h] in facts.DESK_LAMP_HOSTS] or hosts.reachable
        loc[i] = pool[rng.randrange(len(pool))] if pool else floor_at(0)
        return
    if t == "FloorLamp":
        near = [h for h in hosts.free if b.types[h] in facts.FLOOR_LAMP_NEAR] or hosts.free
        loc[i] = floor_at(b.home[near[rng.randrange(len(near))]]) if near else floor_at(0)
        return
    h = _choose_host(rng, t, hosts)
    if h in avoid:  # G1: it would start in the goal's receptacle: redraw among the others
        h = _choose_host(rng, t, hosts, avoid)
    if h >= 0:
        loc[i] = h
        return
    # No receptacle of the scene takes it (a plunger in a bathroom without cabinets): on the floor.
    loc[i] = floor_at(rng.randrange(max(1, len(b.place_pose))))


def _initial_bits(b: _Builder, rng: random.Random, bits: list[int]) -> None:
    """Closed containers, appliances and lamps off; laptops and boxes open half of the time."""
    for i, t in enumerate(b.types):
        if t in ("Laptop", "Box") and rng.random() < 0.5:
            bits[i] |= OPEN


def _start_pose(b: _Builder, rng: random.Random) -> tuple[float, float]:
    if not b.place_pose:
        return (0.0, 0.0)
    xs = [p[0] for p in b.place_pose]
    zs = [p[1] for p in b.place_pose]
    return (round(rng.uniform(min(xs), max(xs)), 2), round(rng.uniform(min(zs), max(zs)), 2))


def _layout(
    b: _Builder,
    ids: list[str],
    slices: dict[int, tuple[int, ...]],
    scene_number: int,
    object_words: tuple[str, ...],
    start: int,
    jitter: list[float],
) -> Layout:
    by_name: dict[str, list[int]] = {}
    for i, oid in enumerate(ids):
        by_name.setdefault(oid.split("|", 1)[0].casefold(), []).append(i)
    poses = list(b.place_pose)
    statics_at: list[list[int]] = [[] for _ in poses]
    for i, f in enumerate(b.flags):
        if f & IS_STATIC and 0 <= b.home[i] < len(poses):
            statics_at[b.home[i]].append(i)
    return Layout(
        scene=scene_number,
        types=tuple(b.types),
        ids=tuple(ids),
        flags=tuple(b.flags),
        home=tuple(b.home),
        jitter=tuple(jitter),
        slices=slices,
        by_name={k: tuple(v) for k, v in by_name.items()},
        place_object=tuple(b.place_object),
        place_pose=tuple(poses),
        dist=_distances(tuple(poses), b.n_base),
        object_words=object_words,
        start=start,
        labels=tuple(facts.natural_word(t) for t in b.types),
        movables=tuple(i for i, f in enumerate(b.flags) if not f & IS_STATIC),
        statics_at=tuple(tuple(v) for v in statics_at),
    )


@lru_cache(maxsize=256)
def _base_distances(poses: tuple[tuple[float, float], ...]) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(math.dist(p, q) for q in poses) for p in poses)


def _distances(poses: tuple[tuple[float, float], ...], n_base: int) -> tuple[tuple[float, ...], ...]:
    """Place-to-place distances: the scene's own places once per scene, the episode's appended."""
    base = _base_distances(poses[:n_base])
    extra = poses[n_base:]
    rows = [row + tuple(math.dist(p, q) for q in extra) for row, p in zip(base, poses, strict=False)]
    rows.extend(tuple(math.dist(p, q) for q in poses) for p in extra)
    return tuple(rows)


def _static_host(b: _Builder, loc: list[int], i: int) -> int:
    where = loc[i]
    while where >= 0 and not b.flags[where] & IS_STATIC:
        where = loc[where]
    return where if where >= 0 else -1


def _floor_place(loc: list[int], i: int, start: int) -> int:
    where = loc[i]
    while where >= 0:
        where = loc[where]
    return FLOOR_BASE - where if where <= FLOOR_BASE else start


# ---------------------------------------------------------------------------------------------- files
def world_to_dict(world: InitialWorld | WorldState) -> dict[str, Any]:
    """A JSON-able description of a world: objects, places and the state, enough to rebuild it exactly."""
    lay = world.layout
    loc = list(world.loc)
    bits = list(world.bits)
    agent = world.agent

    def where(i: int) -> Any:
        w = loc[i]
        if w >= 0:
            return {"in": lay.ids[w]}
        if w == HELD:
            return "held"
        if w == ABSENT:
            return "absent"
        if w == STATIC:
            return {"static": lay.home[i]}
        return {"floor": FLOOR_BASE - w}

    return {
        "format": LAYOUT_FORMAT,
        "scene": lay.scene,
        "object_words": list(lay.object_words),
        "places": [
            {"x": x, "z": z, "object": lay.ids[o] if o >= 0 else None}
            for (x, z), o in zip(lay.place_pose, lay.place_object, strict=True)
        ],
        "start": lay.start,
        "agent": agent,
        "objects": [
            {
                "id": lay.ids[i],
                "type": lay.types[i],
                "where": where(i),
                "open": bool(bits[i] & OPEN),
                "on": bool(bits[i] & ON),
                "jitter": lay.jitter[i],
            }
            for i in range(lay.n)
        ],
    }


def world_from_dict(d: dict[str, Any]) -> InitialWorld:
    """Rebuild a world written by :func:`world_to_dict` (a user-pinned initial state)."""
    from votabench.errors import DataIntegrityError

    try:
        if d.get("format") != LAYOUT_FORMAT:
            raise ValueError(f"unsupported layout format {d.get('format')!r} (expected {LAYOUT_FORMAT})")
        objs = d["objects"]
        index = {o["id"]: k for k, o in enumerate(objs)}
        if len(index) != len(objs):
            raise ValueError("duplicate object ids")
        b = _Builder.empty()
        for p in d["places"]:
            b.add_place((float(p["x"]), float(p["z"])))
        loc: list[int] = []
        bits: list[int] = []
        for o in objs:
            w = o["where"]
            static = isinstance(w, dict) and "static" in w
            b.add_object(o["type"], o["id"], static=static, home=int(w["static"]) if static else -1)
            if static:
                loc.append(STATIC)
            elif w == "held":
                loc.append(HELD)
            elif w == "absent":
                loc.append(ABSENT)
            elif isinstance(w, dict) and "in" in w:
                loc.append(index[w["in"]])
            elif isinstance(w, dict) and "floor" in w:
                loc.append(floor_at(int(w["floor"])))
            else:
                raise ValueError(f"object {o['id']}: bad 'where' {w!r}")
            bits.append((OPEN if o.get("open") else 0) | (ON if o.get("on") else 0))
        for k, p in enumerate(d["places"]):
            b.place_object[k] = index[p["object"]] if p.get("object") else -1
        slices: dict[int, list[int]] = {}
        for k, o in enumerate(objs):
            if o["type"] in facts.SLICED_TO_PARENT and o["id"].count("|") == 4:
                parent = index.get(o["id"].rsplit("|", 1)[0])
                if parent is not None:
                    slices.setdefault(parent, []).append(k)
        ids = [o["id"] for o in objs]
        lay = _layout(
            b,
            ids,
            {k: tuple(v) for k, v in slices.items()},
            int(d["scene"]),
            tuple(d.get("object_words", ())),
            int(d["start"]),
            [float(o.get("jitter", 0.0)) for o in objs],
        )
        return InitialWorld(lay, tuple(loc), tuple(bits), int(d["agent"]))
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise DataIntegrityError(f"layout file is malformed: {e}") from None
