"""One AI2-THOR controller for a run: its start, the per-episode scene restore, and ALFRED's step wrapper.

ALFRED's ``ThorEnv.step`` updates the sticky heated/cooled/cleaned sets after every successful THOR step,
the internal ones inside skills included (SEMANTICS §E.2). :meth:`ThorSession.step` is that wrapper: every
THOR action goes through it, so no skill updates the sets itself.

The controller comes from a factory called on first use: :func:`thor_controller_factory` starts
``ai2thor==2.1.0``'s ``Controller``; tests pass a fake one (``tests/thor/fake_thor.py``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from votabench_thor.traj import AI2ThorUnavailableError

# ALFRED's constants for the THOR session (gen/constants.py) and the reference connector's agent height.
GRID_SIZE = 0.25
CAMERA_HEIGHT_OFFSET = 0.75
AGENT_HEIGHT = 0.9
VISIBILITY_DISTANCE = 1.5
SCREEN_SIZE = 300

ControllerFactory = Callable[[], Any]  # returns a started controller: reset(scene), step(dict), stop()


def thor_controller_factory(
    x_display: str | None = None, quality: str = "MediumCloseFitShadows"
) -> ControllerFactory:
    """A factory that starts ai2thor 2.1.0's ``Controller`` on an X display (imported when called)."""
    display = (x_display or os.environ.get("DISPLAY", ":0")).lstrip(":") or "0"

    def start() -> Any:
        try:
            from ai2thor.controller import Controller
        except ImportError as e:
            raise AI2ThorUnavailableError(
                f"the ai2thor backend needs the `thor` extra: pip install 'votabench[thor]' "
                f"(ai2thor==2.1.0) and an X display ({e})"
            ) from None
        c = Controller(quality=quality)
        c.start(x_display=display, player_screen_height=SCREEN_SIZE, player_screen_width=SCREEN_SIZE)
        return c

    return start


class ReferenceRaised(Exception):
    """Where the reference's executor raises (§B.3): the step becomes an exception result."""


@dataclass
class StickySets:
    """ALFRED's heated/cooled/cleaned object ids: cleared at reset only, never removed (§E.2)."""

    heated: set[str] = field(default_factory=set)
    cooled: set[str] = field(default_factory=set)
    cleaned: set[str] = field(default_factory=set)

    def clear(self) -> None:
        self.heated.clear()
        self.cooled.clear()
        self.cleaned.clear()

    def as_dict(self) -> dict[str, set[str]]:
        return {"heated": self.heated, "cooled": self.cooled, "cleaned": self.cleaned}


class ThorSession:
    """The controller plus what ALFRED's ``ThorEnv`` keeps beside it (sticky sets, reachable positions)."""

    def __init__(self, factory: ControllerFactory) -> None:
        self._factory = factory
        self._controller: Any = None
        self.marks = StickySets()
        self.reachable: list[dict[str, float]] = []

    @property
    def controller(self) -> Any:
        if self._controller is None:
            self._controller = self._factory()
        return self._controller

    @property
    def started(self) -> bool:
        return self._controller is not None

    def close(self) -> None:
        if self._controller is not None:
            self._controller.stop()
            self._controller = None

    # ------------------------------------------------------------------------------------ metadata
    @property
    def metadata(self) -> dict[str, Any]:
        md: dict[str, Any] = self.controller.last_event.metadata
        return md

    def objects(self) -> list[dict[str, Any]]:
        objs: list[dict[str, Any]] = self.metadata["objects"]
        return objs

    def held(self) -> dict[str, Any] | None:
        inv = self.metadata.get("inventoryObjects") or []
        return inv[0] if inv else None

    def frame(self) -> Any:
        return getattr(self.controller.last_event, "frame", None)

    # ---------------------------------------------------------------------------------------- steps
    def step(self, action: str, **args: Any) -> dict[str, Any]:
        """One THOR action, then ALFRED's state updates; the step's metadata.

        Raises :class:`ReferenceRaised` where ALFRED's env raises (a faucet turned on with no sink
        basin in view): THOR has executed the action, the sets are unchanged.
        """
        md: dict[str, Any] = self.controller.step(dict(action=action, **args)).metadata
        if md.get("lastActionSuccess"):
            self._update_sets(action, str(args.get("objectId", "")), md)
        return md

    def _update_sets(self, action: str, oid: str, md: dict[str, Any]) -> None:
        objs = md["objects"]
        if action == "CloseObject" and "Fridge" in oid:
            self.marks.cooled |= set(_first_contents(objs, "Fridge"))
        elif action == "ToggleObjectOn" and "Microwave" in oid:
            self.marks.heated |= set(_first_contents(objs, "Microwave"))
        elif action == "ToggleObjectOn" and "Faucet" in oid:
            faucet = next((o for o in objs if o["objectId"] == oid), None)
            basin = _closest_visible(objs, "SinkBasin", faucet["position"]) if faucet else None
            if basin is None:
                raise ReferenceRaised("No closest SinkBasin found!")
            self.marks.cleaned |= set(basin.get("receptacleObjectIds") or ())
            self._check_clean(basin["objectId"])

    def _check_clean(self, basin_id: str) -> None:
        """ALFRED's ``check_clean``: wait a frame, then wash the dirty things in the basin (cosmetic)."""
        md = self.controller.step({"action": "Pass"}).metadata
        by_id = {o["objectId"]: o for o in md["objects"]}
        basin = by_id.get(basin_id)
        for oid in list((basin or {}).get("receptacleObjectIds") or ()):
            o = by_id.get(oid)
            if o is not None and o.get("dirtyable") and o.get("isDirty"):
                self.controller.step({"action": "CleanObject", "objectId": oid})

    # ---------------------------------------------------------------------------------- the episode
    def _initialize(self) -> dict[str, Any]:
        """ALFRED's ``Initialize`` of the THOR session (grid, camera, visibility), after a reset and again
        before a scene restore, as the reference does."""
        return self.step(
            "Initialize",
            gridSize=GRID_SIZE,
            cameraY=CAMERA_HEIGHT_OFFSET,
            renderImage=True,
            renderDepthImage=False,
            renderClassImage=False,
            renderObjectImage=False,
            visibility_distance=VISIBILITY_DISTANCE,
            makeAgentsVisible=False,
        )

    def reset_scene(self, scene: int) -> dict[str, Any]:
        """ALFRED's ``ThorEnv.reset``: load the floor plan, initialise, clear the sets; the reset metadata
        (the reference takes the Object List from it, before the restore, §B.2)."""
        self.controller.reset(f"FloorPlan{scene}")
        md = self._initialize()
        self.marks.clear()
        return md

    def restore_scene(self, scene: dict[str, Any]) -> None:
        """ALFRED's ``restore_scene`` (poses, toggles, dirty-and-empty) and the connector's reachable
        positions, then the trial's ``init_action`` (§B.1)."""
        self._initialize()
        if scene.get("object_toggles"):
            self.step("SetObjectToggles", objectToggles=scene["object_toggles"])
        if scene.get("dirty_and_empty"):
            self.step("SetStateOfAllObjects", StateChange="CanBeDirty", forceAction=True)
            self.step("SetStateOfAllObjects", StateChange="CanBeFilled", forceAction=False)
        self.step("SetObjectPoses", objectPoses=scene["object_poses"])
        md = self.step("GetReachablePositions")
        # Releases differ in where they answer (``actionReturn`` or ``reachablePositions``): read both.
        self.reachable = list(md.get("actionReturn") or md.get("reachablePositions") or [])
        init = dict(scene["init_action"])
        self.step(init.pop("action"), **init)


def _first_contents(objs: list[dict[str, Any]], name: str) -> list[str]:
    """The contents of the first object whose id contains ``name`` (ALFRED's heat/cool rule)."""
    for o in objs:
        if name in o["objectId"]:
            return list(o.get("receptacleObjectIds") or ())
    return []


def _closest_visible(objs: list[dict[str, Any]], name: str, near: dict[str, float]) -> dict[str, Any] | None:
    """``get_obj_of_type_closest_to_obj``: the visible object matching ``name`` nearest to ``near``."""
    cands = [o for o in objs if name in o["objectId"] and o.get("visible")]
    if not cands:
        return None
    return min(cands, key=lambda o: math.dist(_xyz(o["position"]), _xyz(near)))


def _xyz(p: dict[str, float]) -> tuple[float, float, float]:
    return float(p["x"]), float(p["y"]), float(p["z"])
