"""Fake THOR floor plans and ALFRED traj_data built from votabench's episodes.

:func:`fake_trial` turns the symbolic backend's initial world of (episode, seed) — the scene's static
receptacles from the upstream ``FloorPlanN-openable.json`` with their THOR ids, its objects placed by the
layout sampler — into a :class:`FakeScene` and the ``traj_data.json`` ALFRED would hold for it. The fake's
default arrangement differs from the trial's (every movable object starts on the floor by the start
pose), so the plugin's scene restore (``SetObjectPoses``, ``SetObjectToggles``, ``init_action``) is what
makes the two worlds agree.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fake_thor import FakeController, FakeObject, FakeScene
from votabench_thor import AI2ThorBackend, traj_data_path

from votabench.backends.symbolic import SymbolicBackend
from votabench.data.models import Episode
from votabench.world import facts
from votabench.world.layout import InitialWorld
from votabench.world.state import (
    ABSENT,
    FLOOR_BASE,
    IS_STATIC,
    ON,
    OPEN,
    OPENABLE,
    PICKUP,
    RECEPTACLE,
    SLICEABLE,
    STATIC,
    TOGGLEABLE,
)

GRID = 0.25


@dataclass
class FakeTrial:
    scene: FakeScene
    traj: dict[str, Any]


def _coords(oid: str) -> tuple[float, float, float] | None:
    parts = oid.split("|")
    try:
        return float(parts[1]), float(parts[2]), float(parts[3])
    except (IndexError, ValueError):
        return None


def _name(obj_type: str, oid: str) -> str:
    return f"{obj_type}_{hashlib.sha256(oid.encode()).hexdigest()[:8]}"


def fake_trial(world: InitialWorld) -> FakeTrial:
    """The fake floor plan and traj_data of a symbolic initial world."""
    lay = world.layout
    objs: dict[int, FakeObject] = {}
    # Static objects stand where their THOR id says; doors face their interaction pose.
    for i in range(lay.n):
        f = lay.flags[i]
        if world.loc[i] != STATIC:
            continue
        pose = lay.place_pose[lay.home[i]]
        c = _coords(lay.ids[i]) or (pose[0], 0.9, pose[1])
        face = math.degrees(math.atan2(c[0] - pose[0], c[2] - pose[1])) % 360  # the agent's heading at it
        yaw = {"Fridge": (face + 90) % 360, "Microwave": face}.get(lay.types[i], 0.0)
        objs[i] = _object(lay.types[i], lay.ids[i], list(c), f, world.bits[i], yaw)
    # A faucet stands behind its basin, seen from where the agent uses the basin.
    for i, o in objs.items():
        if o.type == "Faucet":
            basin = next(
                (objs[j] for j in lay.statics_at[lay.home[i]] if lay.types[j] in facts.BASIN_PARENT), None
            )
            if basin is not None:
                px, pz = lay.place_pose[lay.home[i]]
                d = math.hypot(basin.pos[0] - px, basin.pos[2] - pz) or 1.0
                o.pos = [
                    basin.pos[0] + 0.2 * (basin.pos[0] - px) / d,
                    basin.pos[1] + 0.15,
                    basin.pos[2] + 0.2 * (basin.pos[2] - pz) / d,
                ]
    # THOR ids can share a centre (a side table and its drawer); the surface stands above the drawer.
    placed: list[list[float]] = []
    for i in sorted(objs, key=lambda i: (not objs[i].openable, i)):
        o = objs[i]
        while o.receptacle and any(math.dist(o.pos, q) < 0.06 for q in placed):
            o.pos[1] += 0.1
        if o.receptacle:
            placed.append(o.pos)
    # Movable objects, parents before contents: each receptacle's plain contents just above its centre,
    # then its receptacles above those, the second and later ones set aside (see _spread), so that
    # the fake's SetObjectPoses settles every object back into the receptacle it started in.
    order = sorted(
        (i for i in range(lay.n) if world.loc[i] not in (STATIC, ABSENT)), key=lambda i: _depth(world, i)
    )
    for i in order:
        where = world.loc[i]
        if where <= FLOOR_BASE:
            x, z = lay.place_pose[FLOOR_BASE - where]
            pos = [x + 0.05, 0.0, z + 0.05]
        elif where < 0:
            raise ValueError(f"fake_trial: object {lay.ids[i]} starts held; not supported")
        else:
            siblings = [j for j in range(lay.n) if world.loc[j] == where]
            plain = [j for j in siblings if not lay.flags[j] & RECEPTACLE]
            recs = [j for j in siblings if lay.flags[j] & RECEPTACLE]
            px, py, pz = objs[where].pos
            if i in plain:
                pos = [px, py + 0.002 * (plain.index(i) + 1), pz]
            else:
                j = recs.index(i)
                if j and not objs[where].static:
                    raise ValueError(f"fake_trial: two receptacles inside {lay.ids[where]}; not supported")
                dx, dz = _spread(objs, where) if j else (0.0, 0.0)
                pos = [px + 0.14 * j * dx, py + 0.002 * (len(plain) + 1), pz + 0.14 * j * dz]
        objs[i] = _object(lay.types[i], lay.ids[i], pos, lay.flags[i], world.bits[i], 0.0)
    start_x, start_z = lay.place_pose[world.agent]
    start_yaw = 0.0
    if world.agent != lay.start:  # the agent starts at a place (rule P3): facing what stands there
        o = objs[lay.place_object[world.agent]]
        start_yaw = math.degrees(math.atan2(o.pos[0] - start_x, o.pos[2] - start_z)) % 360
    poses = [
        {
            "objectName": o.name,
            "position": dict(zip("xyz", o.pos, strict=True)),
            "rotation": {"x": 0, "y": 0, "z": 0},
        }
        for i, o in objs.items()
        if not o.static
    ]
    toggles = []
    for t in sorted({o.type for o in objs.values() if o.toggleable}):
        states = {o.is_on for o in objs.values() if o.type == t}
        if len(states) == 1:  # THOR sets toggles per type; the default scene has them off
            toggles.append({"objectType": t, "isOn": states.pop()})
            for o in objs.values():
                if o.type == t:
                    o.is_on = False
    # The default arrangement: every movable object on the floor by the start pose.
    defaults = []
    for o in objs.values():
        d = FakeObject(**{**o.__dict__})
        if not d.static:
            d.pos, d.parent = [start_x, 0.0, start_z], None
        defaults.append(d)
    scene = FakeScene(f"FloorPlan{lay.scene}", defaults, _grid(lay, objs), (start_x, start_z, 0.0))
    traj = {
        "scene": {
            "floor_plan": scene.name,
            "object_poses": poses,
            "object_toggles": toggles,
            "dirty_and_empty": True,
            "init_action": {
                "action": "TeleportFull",
                "x": start_x,
                "y": 0.9,
                "z": start_z,
                "rotation": start_yaw,
                "horizon": 30,
                "rotateOnTeleport": True,
            },
        }
    }
    return FakeTrial(scene, traj)


def _spread(objs: dict[int, FakeObject], r: int) -> tuple[float, float]:
    """The direction to set a second receptacle aside in ``r``: the one that keeps it nearest to ``r``'s
    centre relative to every other static receptacle's (cabinets can stand 4 cm apart)."""
    me = objs[r]
    others = [o.pos for k, o in objs.items() if k != r and o.static and o.receptacle]

    def margin(d: tuple[float, float]) -> float:
        q = [me.pos[0] + 0.4 * d[0], me.pos[1], me.pos[2] + 0.4 * d[1]]
        return min((math.dist(q, o) for o in others), default=1.0) - 0.4

    dirs = [(math.sin(math.radians(a)), math.cos(math.radians(a))) for a in range(0, 360, 45)]
    return max(dirs, key=margin)


def _depth(world: InitialWorld, i: int) -> int:
    d, where = 0, world.loc[i]
    while where >= 0:
        d, where = d + 1, world.loc[where]
    return d


def _object(obj_type: str, oid: str, pos: list[float], f: int, bits: int, yaw: float) -> FakeObject:
    static = bool(f & IS_STATIC)
    box = 0.3 if obj_type in facts.BASIN_PARENT else 0.45 if static else 0.12
    return FakeObject(
        oid,
        obj_type,
        _name(obj_type, oid),
        pos,
        yaw,
        pickupable=bool(f & PICKUP),
        receptacle=bool(f & RECEPTACLE),
        openable=bool(f & OPENABLE),
        toggleable=bool(f & TOGGLEABLE),
        sliceable=bool(f & SLICEABLE),
        dirtyable=obj_type in facts.CLEANABLE,
        static=static,
        box=box,
        is_open=bool(bits & OPEN),
        is_on=bool(bits & ON),
    )


def _grid(lay: Any, objs: dict[int, FakeObject]) -> list[tuple[float, float]]:
    """A 0.25 m grid around the scene's places, minus the floor that furniture stands on (0.4 m around
    a static object), plus every place the agent can stand at."""
    xs = [p[0] for p in lay.place_pose]
    zs = [p[1] for p in lay.place_pose]
    statics = [o.pos for o in objs.values() if o.static]
    out = {(round(x, 2), round(z, 2)) for x, z in lay.place_pose}
    x = math.floor((min(xs) - 0.75) / GRID) * GRID
    while x <= max(xs) + 0.75:
        z = math.floor((min(zs) - 0.75) / GRID) * GRID
        while z <= max(zs) + 0.75:
            if all(math.hypot(x - s[0], z - s[2]) > 0.4 for s in statics):
                out.add((round(x, 2), round(z, 2)))
            z += GRID
        x += GRID
    return sorted(out)


def thor_backend(
    episode: Episode, seed: int, tmp: Path, *, rules: str = "reference", **fake_args: Any
) -> tuple[AI2ThorBackend, FakeController]:
    """The plugin's backend on a fake controller that holds the symbolic world of (episode, seed)."""
    trial = fake_trial(SymbolicBackend().initial_world(episode, seed))
    p = traj_data_path(episode, tmp)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(trial.traj))
    fake_args.setdefault("fits", facts.fits)
    fake = FakeController({trial.scene.name: trial.scene}, **fake_args)
    backend = AI2ThorBackend(
        alfred_data=tmp, observation="none", rules=rules, controller_factory=lambda: fake
    )
    return backend, fake


# ------------------------------------------------------------------------------------ a small kitchen
def _thor_id(obj_type: str, x: float, y: float, z: float) -> str:
    return f"{obj_type}|{x:+06.2f}|{y:+06.2f}|{z:+06.2f}"


def _obj(obj_type: str, x: float, y: float, z: float, **kw: Any) -> FakeObject:
    oid = kw.pop("oid", None) or _thor_id(obj_type, x, y, z)
    return FakeObject(oid, obj_type, _name(obj_type, oid), [x, y, z], **kw)


def mini_kitchen(*, basin: bool = True) -> tuple[FakeScene, list[dict[str, Any]]]:
    """A hand-made kitchen and the object poses of its trial (movable objects, as ALFRED records them).

    Counter top (apple, knife, plate with a tomato, a closed box) at z=+2; fridge (an egg inside) at
    x=+2 facing -x; microwave at x=-2 facing +x; sink basin and faucet at z=-2; a closed cabinet at
    (+2, +2); a garbage can at (-2, +2). The agent starts at the origin facing +z.
    """
    counter = _obj("CounterTop", 0.0, 0.9, 2.0, receptacle=True, static=True)
    fridge = _obj("Fridge", 2.0, 0.9, 0.0, yaw=180.0, receptacle=True, openable=True, static=True)
    micro = _obj(
        "Microwave", -2.0, 1.2, 0.0, yaw=90.0, receptacle=True, openable=True, toggleable=True, static=True
    )
    sink = _obj("Sink", 0.0, 0.9, -2.0, static=True)
    statics = [
        counter,
        fridge,
        micro,
        sink,
        _obj("Faucet", 0.0, 1.05, -2.25, toggleable=True, static=True),
        _obj("Cabinet", 2.0, 0.5, 2.0, receptacle=True, openable=True, static=True),
        _obj("GarbageCan", -2.0, 0.0, 2.0, receptacle=True, static=True),
    ]
    if basin:
        statics.append(
            _obj(
                "SinkBasin", 0.0, 0.9, -2.0, oid=f"{sink.id}|SinkBasin", receptacle=True, static=True, box=0.3
            )
        )
    c, f = counter.pos, fridge.pos
    plate = _obj(
        "Plate", c[0], c[1] + 0.006, c[2], pickupable=True, receptacle=True, dirtyable=True, box=0.12
    )
    movables = [
        _obj("Apple", c[0], c[1] + 0.002, c[2], pickupable=True, sliceable=True, dirtyable=True),
        _obj("Knife", c[0], c[1] + 0.004, c[2], pickupable=True, dirtyable=True),
        plate,
        _obj("Tomato", c[0], c[1] + 0.008, c[2], pickupable=True, sliceable=True),
        _obj(
            "Box", c[0] + 0.3, c[1] + 0.006, c[2], pickupable=True, receptacle=True, openable=True, box=0.12
        ),
        _obj("Egg", f[0], f[1] + 0.002, f[2], pickupable=True),
    ]
    poses = [
        {
            "objectName": o.name,
            "position": dict(zip("xyz", o.pos, strict=True)),
            "rotation": {"x": 0, "y": 0, "z": 0},
        }
        for o in movables
    ]
    for o in movables:  # the floor plan's own arrangement: everything on the floor by the door
        o.pos = [0.0, 0.0, -0.5]
    reachable = [
        (round(x * GRID, 2), round(z * GRID, 2))
        for x in range(-11, 12)
        for z in range(-11, 12)
        if all(math.hypot(x * GRID - s.pos[0], z * GRID - s.pos[2]) > 0.4 for s in statics)
    ]
    return FakeScene("FloorPlan1", statics + movables, reachable, (0.0, 0.0, 0.0)), poses


def mini_episode(task_type: str = "pick_heat_then_place_in_recep", **goal: Any) -> Episode:
    from votabench.data.models import TYPE_LABELS, GoalParams

    params = GoalParams(**({"object": "Apple", "parent": "CounterTop"} | goal))
    return Episode(
        id="trial_T00000000_000000_000000#0",
        split="seen",
        task_type=task_type,
        type_label=TYPE_LABELS[task_type],
        scene=1,
        room_type="kitchen",
        goal=params,
        instruction="Heat an apple and put it on the counter.",
        instruction_source="human",
        expert_plan=(),
        expert_length=None,
        trial_id="trial_T00000000_000000_000000",
        repeat_idx=0,
        task=f"{task_type}-Apple-None-CounterTop-1/trial_T00000000_000000_000000",
    )


def mini_backend(
    tmp: Path,
    *,
    rules: str = "reference",
    basin: bool = True,
    episode: Episode | None = None,
    **fake_args: Any,
) -> tuple[AI2ThorBackend, FakeController, Episode]:
    """The plugin on the fake small kitchen, reset and ready; the fake and the episode beside it."""
    scene, poses = mini_kitchen(basin=basin)
    episode = episode or mini_episode()
    p = traj_data_path(episode, tmp)
    p.parent.mkdir(parents=True, exist_ok=True)
    init = {"action": "TeleportFull", "x": 0.0, "y": 0.9, "z": 0.0, "rotation": 0, "horizon": 30}
    p.write_text(json.dumps({"scene": {"object_poses": poses, "dirty_and_empty": True, "init_action": init}}))
    fake_args.setdefault("fits", facts.fits)
    fake = FakeController({scene.name: scene}, **fake_args)
    backend = AI2ThorBackend(
        alfred_data=tmp, observation="none", rules=rules, controller_factory=lambda: fake
    )
    backend.reset(episode)
    return backend, fake, episode
