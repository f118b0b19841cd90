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

import random
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import votabench.vocab as vocab
from votabench.world import facts
from votabench.world.builder import Builder, freeze_layout, make_id
from votabench.world.goal_guard import GoalGuard, settle
from votabench.world.goals import goal_for
from votabench.world.hints import description_hints
from votabench.world.placement import Hosts, place_free_into
from votabench.world.planfit import fit_plan
from votabench.world.skills import parse_step
from votabench.world.state import (
    ABSENT,
    FLOOR_BASE,
    HELD,
    INHERITED,
    IS_SLICE,
    IS_STATIC,
    OPEN,
    Layout,
    WorldState,
)

if TYPE_CHECKING:
    from votabench.data.models import Episode, Scene
    from votabench.world.rules import Rules

_NON_PICKUP_MOVABLES = ("DeskLamp", "FloorLamp")
_KITCHEN_ANCHORS = ("CounterTop",)


def stable_rng(*parts: object) -> random.Random:
    """A Random seeded from sha256 of the parts: independent of PYTHONHASHSEED and of the process."""
    return vocab.stable_rng(*parts, sep=":", byteorder="big")  # every layout depends on this exact seed


# ---------------------------------------------------------------------------------------------- scene
def _add_basin(
    b: Builder, basin_type: str, basin_id: str, pose: tuple[float, float], with_faucet: bool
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
        b.add_static("Faucet", make_id("Faucet", x, y + 0.15, z + 0.25), pose, place)
    return basin


_SCENE_BASES: dict[tuple[int, int, int], Builder] = {}


def _scene_base(scene: Scene) -> Builder:
    """The static objects and places of a scene (identical for all its episodes), cached by scene."""
    # Keyed by number and sizes, not by the Scene itself: hashing a whole Scene costs more than a build.
    key = (scene.number, len(scene.receptacles), len(scene.object_types))
    base = _SCENE_BASES.get(key)
    if base is None:
        base = _SCENE_BASES[key] = _build_scene_base(scene)
    return base


def _build_scene_base(scene: Scene) -> Builder:
    rng = stable_rng("scene", scene.number)
    b = Builder.empty()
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
    b: Builder, rng: random.Random, obj_type: str, scene: Scene, with_faucet: bool = True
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
    oid = make_id(obj_type, x + dx, y, z + dz)
    while oid in b.ids:  # two burners never share an id
        dx += 0.25
        oid = make_id(obj_type, x + dx, y, z + dz)
    if obj_type in facts.BASIN_PARENT:  # THOR names a basin after its parent: Sink|x|y|z|SinkBasin
        parent_id = make_id(facts.BASIN_PARENT[obj_type], x + dx, y, z + dz)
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
    hosts = Hosts(b)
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
                place_free_into(b.loc, b, rng, i, hosts, guard.avoid(b.types, b.loc, i))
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
    # Instance lookup reads only id prefixes, which provisional ids already have: one Layout serves the
    # dry run, then gets the final ids.
    words = facts.prompt_object_words(scene.object_types)
    layout = freeze_layout(b, _provisional_ids(b, slices), slices, scene.number, words, start, jitter)
    if lazy:
        hints = {t: description_hints(episode, t) for t in sorted({b.types[i] for i in lazy})}
        loc, bits, agent = fit_plan(
            layout, loc, bits, agent, lazy, episode.expert_plan, rules, rng, hosts.reachable, hints, guard
        )
    for i in lazy:
        if loc[i] == ABSENT:  # mentioned, but the dry run never reached it
            place_free_into(loc, b, rng, i, hosts, guard.avoid(b.types, loc, i))
    if guard.active:  # G2: the finished start state, checked with the goal checker itself
        s = WorldState(layout, loc, bits, rules)
        s.agent = agent
        settle(goal_for(episode, layout), s)
    ids = _final_ids(b, loc, slices, start, rng)
    return InitialWorld(replace(layout, ids=tuple(ids)), tuple(loc), tuple(bits), agent)


def _provisional_ids(b: Builder, slices: dict[int, tuple[int, ...]]) -> list[str]:
    """Ids with the right prefixes (all that instance lookup reads) before positions are known."""
    ids = [oid or f"{t}|tmp{i}|0|0" for i, (t, oid) in enumerate(zip(b.types, b.ids, strict=True))]
    for whole, pieces in slices.items():
        for k, j in enumerate(pieces, 1):
            ids[j] = f"{ids[whole]}|{b.types[j]}_{k}"
    return ids


def _final_ids(
    b: Builder, loc: list[int], slices: dict[int, tuple[int, ...]], start: int, rng: random.Random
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
        oid = make_id(b.types[i], x + uniform(-0.3, 0.3), y + uniform(0.0, 0.1), z + uniform(-0.3, 0.3))
        while oid in taken:
            oid = make_id(b.types[i], x + uniform(-0.6, 0.6), y, z + uniform(-0.6, 0.6))
        ids[i] = oid
        taken.add(oid)
    for whole, pieces in slices.items():
        for k, j in enumerate(pieces, 1):
            ids[j] = f"{ids[whole]}|{b.types[j]}_{k}"
    return ids


def _plan_names(plan: tuple[str, ...]) -> set[str]:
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


def _ensure_goal_statics(b: Builder, rng: random.Random, episode: Episode, scene: Scene) -> None:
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
            b.add_static("Faucet", make_id("Faucet", x, y + 0.15, z + 0.25), b.place_pose[p], p)


def _initial_bits(b: Builder, rng: random.Random, bits: list[int]) -> None:
    """Closed containers, appliances and lamps off; laptops and boxes open half of the time."""
    for i, t in enumerate(b.types):
        if t in ("Laptop", "Box") and rng.random() < 0.5:
            bits[i] |= OPEN


def _start_pose(b: Builder, rng: random.Random) -> tuple[float, float]:
    if not b.place_pose:
        return (0.0, 0.0)
    xs = [p[0] for p in b.place_pose]
    zs = [p[1] for p in b.place_pose]
    return (round(rng.uniform(min(xs), max(xs)), 2), round(rng.uniform(min(zs), max(zs)), 2))


def _static_host(b: Builder, loc: list[int], i: int) -> int:
    where = loc[i]
    while where >= 0 and not b.flags[where] & IS_STATIC:
        where = loc[where]
    return where if where >= 0 else -1


def _floor_place(loc: list[int], i: int, start: int) -> int:
    where = loc[i]
    while where >= 0:
        where = loc[where]
    return FLOOR_BASE - where if where <= FLOOR_BASE else start
