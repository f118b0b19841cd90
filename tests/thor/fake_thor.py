"""A fake AI2-THOR 2.1.0 controller: a small, consistent state machine that answers like THOR's metadata.

No canned answers: objects have positions and one direct receptacle each, the agent has a pose, and
``visible``, ``distance``, ``receptacleObjectIds``, ``parentReceptacles`` and every action's success follow
from that state. Where THOR's physics decides, the fake uses a simple model, stated here:

* **geometry is planar**: ``distance`` and visibility use (x, z). An object is ``visible`` when it is
  within ``visibility_distance`` of the agent, inside the 90° horizontal field of view, and not inside a
  closed openable receptacle; the held object and its contents are always visible;
* **containment**: ``parentReceptacles`` is the chain of receptacles around an object, innermost first
  (``None`` when there is none); ``receptacleObjectIds`` the direct contents (``[]`` for a receptacle,
  ``None`` for anything else). ``SetObjectPoses`` settles an object posed above the floor into the
  receptacle whose box holds its position and whose centre, below it, is nearest; at floor
  height it lies on the floor. Objects not listed in ``SetObjectPoses`` are removed, as THOR does;
* **placement**: ``PutObject`` needs the held object, a visible receptacle (``forceAction`` lifts only the
  type restrictions, as in THOR), open if openable, and room: ``fits(held_type, receptacle_type)``
  stands for the physics (ALFRED's table by default). ``DropHandObject`` lays the object on the floor
  in front of the agent. Moving an object moves its contents;
* **state changes** fail when redundant (open an open fridge) or out of view; an open microwave cannot be
  turned on (``microwave_requires_closed``); ``SliceObject`` needs a knife in hand only when
  ``slice_requires_knife``, removes the object and adds three ``<id>|<Type>Sliced_k`` pieces where it was;
* **moves**: ``TeleportFull`` and ``Move*`` succeed only onto reachable grid points not in ``blocked``.

Every action received is appended to ``actions`` so tests can check what a skill sent.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

KNIVES = ("Knife", "ButterKnife")
MOVE_DIRECTIONS = {"MoveAhead": 0.0, "MoveRight": 90.0, "MoveBack": 180.0, "MoveLeft": 270.0}
FLOOR_Y = 0.01  # a posed object below this height lies on the floor
AGENT_Y = 0.9


@dataclass
class FakeObject:
    """One sim object of the fake floor plan."""

    id: str
    type: str
    name: str
    pos: list[float]  # x, y, z
    yaw: float = 0.0
    pickupable: bool = False
    receptacle: bool = False
    openable: bool = False
    toggleable: bool = False
    sliceable: bool = False
    dirtyable: bool = False
    static: bool = False
    box: float = 0.45  # half extent of the receptacle's trigger box
    is_open: bool = False
    is_on: bool = False
    is_dirty: bool = False
    is_sliced: bool = False
    parent: str | None = None


@dataclass
class FakeScene:
    """A floor plan: its objects in their default arrangement, the reachable grid and the start pose."""

    name: str
    objects: list[FakeObject]
    reachable: list[tuple[float, float]]
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, z, yaw


@dataclass
class FakeEvent:
    metadata: dict[str, Any]
    frame: np.ndarray


@dataclass
class FakeController:
    """Answers ``reset(scene)`` / ``step(action)`` like ai2thor 2.1.0's ``Controller`` (see module doc)."""

    scenes: Mapping[str, FakeScene]
    fits: Callable[[str, str], bool] = lambda held, recep: True
    slice_requires_knife: bool = False
    microwave_requires_closed: bool = True
    visibility_distance: float = 1.5
    fov: float = 90.0
    n_slices: int = 3
    blocked: set[tuple[float, float]] = field(default_factory=set)
    actions: list[dict[str, Any]] = field(default_factory=list)
    started: bool = False
    stopped: bool = False

    def __post_init__(self) -> None:
        self._objs: dict[str, FakeObject] = {}
        self._scene: FakeScene | None = None
        self._agent = [0.0, 0.0]
        self._yaw = 0.0
        self._horizon = 0.0
        self._held: str | None = None
        self._reachable_answer: list[dict[str, float]] | None = None
        self.last_event: FakeEvent | None = None

    # ------------------------------------------------------------------------------ the Controller
    def start(self, **kwargs: Any) -> None:
        self.started = True

    def stop(self) -> None:
        self.stopped = True

    def reset(self, scene_name: str) -> FakeEvent:
        if scene_name not in self.scenes:
            raise ValueError(f"fake THOR has no scene {scene_name!r}")
        scene = self._scene = self.scenes[scene_name]
        self._objs = {o.id: copy.deepcopy(o) for o in scene.objects}
        self._agent = [scene.start[0], scene.start[1]]
        self._yaw, self._horizon, self._held = scene.start[2], 0.0, None
        self._reachable_answer = None
        self.actions.append({"action": "reset", "sceneName": scene_name})
        return self._event("Reset", True, "")

    def step(self, action: dict[str, Any] | str, **kwargs: Any) -> FakeEvent:
        a = dict(action) if isinstance(action, dict) else {"action": action, **kwargs}
        self.actions.append(a)
        if self._scene is None:
            raise RuntimeError("fake THOR: step() before reset()")
        name = a.get("action", "")
        handler = getattr(self, f"_do_{name}", None)
        if name in MOVE_DIRECTIONS:
            ok, err = self._move(MOVE_DIRECTIONS[name])
        elif handler is None:
            ok, err = False, f"Invalid action: {name}"
        else:
            ok, err = handler(a)
        return self._event(name, ok, err)

    # ---------------------------------------------------------------------------------- geometry
    def _dist(self, o: FakeObject) -> float:
        return math.hypot(o.pos[0] - self._agent[0], o.pos[2] - self._agent[1])

    def _chain(self, o: FakeObject) -> list[FakeObject]:
        out, p = [], o.parent
        while p is not None:
            r = self._objs[p]
            if r is o or r in out:
                raise AssertionError(f"fake THOR: containment cycle through {o.id}")
            out.append(r)
            p = r.parent
        return out

    def _enclosed(self, o: FakeObject) -> bool:
        return any(r.openable and not r.is_open for r in self._chain(o))

    def _carried(self, o: FakeObject) -> bool:
        return self._held is not None and (
            o.id == self._held or any(r.id == self._held for r in self._chain(o))
        )

    def _visible(self, o: FakeObject) -> bool:
        if self._carried(o):
            return True
        if self._enclosed(o):
            return False
        d = self._dist(o)
        if d > self.visibility_distance:
            return False
        if d < 0.05:
            return True
        bearing = math.degrees(math.atan2(o.pos[0] - self._agent[0], o.pos[2] - self._agent[1]))
        off = abs((bearing - self._yaw + 180.0) % 360.0 - 180.0)
        return off <= self.fov / 2

    def _contents(self, r: FakeObject) -> list[FakeObject]:
        return [o for o in self._objs.values() if o.parent == r.id]

    def _move_to(self, o: FakeObject, pos: list[float]) -> None:
        """Move ``o`` and everything in it by the same offset."""
        d = [pos[k] - o.pos[k] for k in range(3)]
        for c in [o, *self._all_inside(o)]:
            c.pos = [c.pos[k] + d[k] for k in range(3)]

    def _all_inside(self, r: FakeObject) -> list[FakeObject]:
        out = self._contents(r)
        for c in list(out):
            out.extend(self._all_inside(c))
        return out

    def _slot(self, r: FakeObject) -> list[float]:
        """Where a new content of ``r`` goes: above its centre, one step higher per content."""
        k = len(self._contents(r))
        return [r.pos[0], r.pos[1] + 0.02 * (k + 1), r.pos[2]]

    def _hand(self) -> list[float]:
        yaw = math.radians(self._yaw)
        return [self._agent[0] + 0.3 * math.sin(yaw), 1.0, self._agent[1] + 0.3 * math.cos(yaw)]

    def _reachable(self, x: float, z: float) -> bool:
        assert self._scene is not None
        if any(abs(x - bx) < 0.01 and abs(z - bz) < 0.01 for bx, bz in self.blocked):
            return False
        return any(abs(x - rx) < 0.01 and abs(z - rz) < 0.01 for rx, rz in self._scene.reachable)

    def _target(self, a: dict[str, Any], key: str = "objectId") -> FakeObject | None:
        return self._objs.get(str(a.get(key, "")))

    # ------------------------------------------------------------------------------------ actions
    def _do_Initialize(self, a: dict[str, Any]) -> tuple[bool, str]:
        self.visibility_distance = float(a.get("visibility_distance", self.visibility_distance))
        return True, ""

    def _do_Pass(self, a: dict[str, Any]) -> tuple[bool, str]:
        return True, ""

    def _do_GetReachablePositions(self, a: dict[str, Any]) -> tuple[bool, str]:
        assert self._scene is not None
        self._reachable_answer = [
            {"x": x, "y": AGENT_Y, "z": z} for x, z in self._scene.reachable if (x, z) not in self.blocked
        ]
        return True, ""

    def _do_SetObjectToggles(self, a: dict[str, Any]) -> tuple[bool, str]:
        for t in a.get("objectToggles") or ():
            for o in self._objs.values():
                if o.toggleable and o.type == t["objectType"]:
                    o.is_on = bool(t["isOn"])
        return True, ""

    def _do_SetStateOfAllObjects(self, a: dict[str, Any]) -> tuple[bool, str]:
        if a.get("StateChange") == "CanBeDirty":
            for o in self._objs.values():
                o.is_dirty = o.is_dirty or o.dirtyable
        return True, ""

    def _do_SetObjectPoses(self, a: dict[str, Any]) -> tuple[bool, str]:
        poses = {p["objectName"]: p for p in a.get("objectPoses") or ()}
        for o in list(self._objs.values()):
            if o.static:
                continue
            pose = poses.get(o.name)
            if pose is None:
                del self._objs[o.id]  # THOR removes the movable objects the poses do not list
                continue
            o.pos = [float(pose["position"][k]) for k in ("x", "y", "z")]
            o.yaw = float(pose.get("rotation", {}).get("y", 0.0))
            o.parent = None
        if self._held is not None and self._held not in self._objs:
            self._held = None
        for o in self._objs.values():
            if not o.static and o.pos[1] >= FLOOR_Y and o.id != self._held:
                o.parent = self._settle(o)
        return True, ""

    def _settle(self, o: FakeObject) -> str | None:
        """Where a posed object comes to rest: the nearest receptacle centre below it whose box
        holds its position."""
        best: tuple[float, str] | None = None
        for r in self._objs.values():
            if not r.receptacle or r.pos[1] >= o.pos[1]:  # strictly below: no cycles
                continue
            if all(abs(o.pos[k] - r.pos[k]) <= r.box for k in range(3)):
                key = (math.dist(o.pos, r.pos), r.id)
                if best is None or key < best:
                    best = key
        return best[1] if best else None

    def _do_TeleportFull(self, a: dict[str, Any]) -> tuple[bool, str]:
        x, z = float(a["x"]), float(a["z"])
        if not self._reachable(x, z):
            return False, f"Teleport failed: ({x:.2f}, {z:.2f}) is not a reachable position"
        self._agent = [x, z]
        self._yaw = float(a.get("rotation", self._yaw)) % 360.0
        self._horizon = float(a.get("horizon", self._horizon))
        return True, ""

    def _move(self, direction: float) -> tuple[bool, str]:
        yaw = math.radians(self._yaw + direction)
        x, z = self._agent[0] + 0.25 * math.sin(yaw), self._agent[1] + 0.25 * math.cos(yaw)
        if not self._reachable(round(x, 2), round(z, 2)):
            return False, "Agent is blocked from moving there"
        self._agent = [round(x, 2), round(z, 2)]
        if self._held is not None:
            self._move_to(self._objs[self._held], self._hand())
        return True, ""

    def _do_RotateLeft(self, a: dict[str, Any]) -> tuple[bool, str]:
        self._yaw = (self._yaw - 90.0) % 360.0
        return True, ""

    def _do_RotateRight(self, a: dict[str, Any]) -> tuple[bool, str]:
        self._yaw = (self._yaw + 90.0) % 360.0
        return True, ""

    def _do_LookUp(self, a: dict[str, Any]) -> tuple[bool, str]:
        if self._horizon - 30.0 < -30.0:
            return False, "Agent's camera cannot look up further"
        self._horizon -= 30.0
        return True, ""

    def _do_LookDown(self, a: dict[str, Any]) -> tuple[bool, str]:
        if self._horizon + 30.0 > 60.0:
            return False, "Agent's camera cannot look down further"
        self._horizon += 30.0
        return True, ""

    def _do_RotateHand(self, a: dict[str, Any]) -> tuple[bool, str]:
        return (True, "") if self._held is not None else (False, "Agent is not holding an object")

    def _do_PickupObject(self, a: dict[str, Any]) -> tuple[bool, str]:
        o = self._target(a)
        if o is None:
            return False, f"Object ID {a.get('objectId')} not found"
        if not o.pickupable:
            return False, f"{o.id} is not pickupable"
        if self._held is not None:
            return False, "Agent's hand is already holding an object"
        if not a.get("forceAction") and not self._visible(o):
            return False, f"{o.id} is not visible"
        o.parent = None
        self._held = o.id
        self._move_to(o, self._hand())
        return True, ""

    def _do_PutObject(self, a: dict[str, Any]) -> tuple[bool, str]:
        if self._held is None or a.get("objectId") != self._held:
            return False, "Agent is not holding that object"
        held, r = self._objs[self._held], self._target(a, "receptacleObjectId")
        if r is None:
            return False, f"Object ID {a.get('receptacleObjectId')} not found"
        if not r.receptacle:
            return False, f"{r.id} is not a receptacle"
        if r.id == held.id or self._carried(r):
            return False, "an object cannot be put into itself"
        if not self._visible(r):
            return False, f"{r.id} is not visible"
        if r.openable and not r.is_open:
            return False, f"{r.id} is closed"
        if not self.fits(held.type, r.type):
            return False, f"no room for {held.type} in {r.id}"
        self._move_to(held, self._slot(r))
        held.parent, self._held = r.id, None
        return True, ""

    def _do_DropHandObject(self, a: dict[str, Any]) -> tuple[bool, str]:
        if self._held is None:
            return False, "Agent is not holding an object"
        held = self._objs[self._held]
        x, _, z = self._hand()
        self._move_to(held, [x, 0.0, z])
        held.parent, self._held = None, None
        return True, ""

    def _do_OpenObject(self, a: dict[str, Any]) -> tuple[bool, str]:
        return self._set_open(a, True)

    def _do_CloseObject(self, a: dict[str, Any]) -> tuple[bool, str]:
        return self._set_open(a, False)

    def _set_open(self, a: dict[str, Any], value: bool) -> tuple[bool, str]:
        o = self._target(a)
        if o is None or not o.openable:
            return False, f"{a.get('objectId')} is not openable"
        if not self._visible(o):
            return False, f"{o.id} is not visible"
        if o.is_open == value:
            return False, f"{o.id} is already {'open' if value else 'closed'}"
        o.is_open = value
        return True, ""

    def _do_ToggleObjectOn(self, a: dict[str, Any]) -> tuple[bool, str]:
        return self._toggle(a, True)

    def _do_ToggleObjectOff(self, a: dict[str, Any]) -> tuple[bool, str]:
        return self._toggle(a, False)

    def _toggle(self, a: dict[str, Any], value: bool) -> tuple[bool, str]:
        o = self._target(a)
        if o is None or not o.toggleable:
            return False, f"{a.get('objectId')} is not toggleable"
        if not self._visible(o):
            return False, f"{o.id} is not visible"
        if o.is_on == value:
            return False, f"{o.id} is already {'on' if value else 'off'}"
        if value and o.type == "Microwave" and o.is_open and self.microwave_requires_closed:
            return False, f"{o.id} is open"
        o.is_on = value
        return True, ""

    def _do_SliceObject(self, a: dict[str, Any]) -> tuple[bool, str]:
        o = self._target(a)
        if o is None or not o.sliceable or o.is_sliced:
            return False, f"{a.get('objectId')} cannot be sliced"
        if not self._visible(o) or self._carried(o):
            return False, f"{o.id} is not visible or is held"
        held = self._objs[self._held] if self._held else None
        if self.slice_requires_knife and (held is None or held.type not in KNIVES):
            return False, "Agent must be holding a knife to slice"
        del self._objs[o.id]
        for k in range(1, self.n_slices + 1):
            sid = f"{o.id}|{o.type}Sliced_{k}"
            piece = FakeObject(
                sid,
                f"{o.type}Sliced",
                f"{o.name}_Slice_{k}",
                [o.pos[0], o.pos[1] + 0.01 * k, o.pos[2]],
                pickupable=True,
                dirtyable=o.dirtyable,
                parent=o.parent,
            )
            self._objs[sid] = piece
        return True, ""

    def _do_CleanObject(self, a: dict[str, Any]) -> tuple[bool, str]:
        o = self._target(a)
        if o is None or not o.dirtyable:
            return False, f"{a.get('objectId')} cannot be cleaned"
        o.is_dirty = False
        return True, ""

    # ----------------------------------------------------------------------------------- metadata
    def _event(self, action: str, ok: bool, err: str) -> FakeEvent:
        objs = list(self._objs.values())
        contents: dict[str, list[str]] = {}
        for o in objs:
            if o.parent is not None:
                contents.setdefault(o.parent, []).append(o.id)
        meta_objs = []
        for o in objs:
            chain = [r.id for r in self._chain(o)]
            meta_objs.append(
                {
                    "objectId": o.id,
                    "objectType": o.type,
                    "name": o.name,
                    "position": {"x": o.pos[0], "y": o.pos[1], "z": o.pos[2]},
                    "rotation": {"x": 0.0, "y": o.yaw, "z": 0.0},
                    "visible": self._visible(o),
                    "distance": self._dist(o),
                    "pickupable": o.pickupable,
                    "isPickedUp": o.id == self._held,
                    "moveable": not o.static and not o.pickupable,
                    "receptacle": o.receptacle,
                    "receptacleObjectIds": list(contents.get(o.id, [])) if o.receptacle else None,
                    "parentReceptacles": chain or None,
                    "openable": o.openable,
                    "isOpen": o.is_open,
                    "toggleable": o.toggleable,
                    "isToggled": o.is_on,
                    "sliceable": o.sliceable,
                    "isSliced": o.is_sliced,
                    "dirtyable": o.dirtyable,
                    "isDirty": o.is_dirty,
                    "cookable": False,
                    "isCooked": False,
                    "temperature": "RoomTemp",
                }
            )
        held = self._objs.get(self._held) if self._held else None
        metadata = {
            "sceneName": self._scene.name if self._scene else "",
            "objects": meta_objs,
            "agent": {
                "position": {"x": self._agent[0], "y": AGENT_Y, "z": self._agent[1]},
                "rotation": {"x": 0.0, "y": self._yaw, "z": 0.0},
                "cameraHorizon": self._horizon,
            },
            "inventoryObjects": [{"objectId": held.id, "objectType": held.type}] if held else [],
            "lastAction": action,
            "lastActionSuccess": ok,
            "errorMessage": err,
            "actionReturn": None,
            "reachablePositions": self._reachable_answer if action == "GetReachablePositions" else None,
            "screenWidth": 300,
            "screenHeight": 300,
        }
        shade = min(255, 16 * sum(m["visible"] for m in meta_objs))
        frame = np.full((30, 30, 3), shade, dtype=np.uint8)  # a tiny frame whose shade follows the view
        self.last_event = FakeEvent(metadata, frame)
        return self.last_event
