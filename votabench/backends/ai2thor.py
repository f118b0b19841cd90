"""An AI2-THOR 2.1.0 backend: the reference evaluator's skills on the real simulator.

.. warning::
   **Untested against a live simulator.** votabench's CI and development machines have no display,
   no GPU and no AI2-THOR build, so this module has only been exercised up to the point where it
   needs ``ai2thor`` (the clear errors below are tested). It follows the reference's
   ``alfred_evaluator_former.py`` and ``thor_connector.py`` rule by rule; please report any divergence
   you observe with a live ``ai2thor==2.1.0``.

Requirements, beyond votabench itself:

* ``pip install "votabench[thor]"`` (``ai2thor==2.1.0``, the version ALFRED and VoTa-Bench use), an X
  display (or ``x_display=``) and the Unity build that ai2thor downloads on first start;
* ALFRED's per-trial ``traj_data.json`` files (``json_2.1.0/<split>/<task>/traj_data.json``, from the
  ALFRED release), given as ``alfred_data=DIR`` or ``$VOTABENCH_ALFRED_DATA``. They hold the initial
  object poses, toggles and agent pose that the pinned VoTa-Bench files lack (docs/data.md).

Per episode (as the reference's loop does): reset to ``FloorPlan<n>``, take the Object List from that
reset event, restore the trial's scene (object poses, toggles, dirty-and-empty flag), run its
``init_action``, precompute the reachable positions. Steps are dispatched by prefix like the reference
(``thor_connector.py``) and return its exact messages; goal conditions are ALFRED's (``env/tasks.py``)
over THOR metadata with the sticky heated/cooled/cleaned sets (``env/thor_env.py``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from votabench.backends.base import GoalCondition, GoalReport, Observation, StepOutcome, StepResult
from votabench.errors import VotabenchError
from votabench.wording import a_an
from votabench.world.facts import ithor_name, natural_word, prompt_object_words

if TYPE_CHECKING:
    from votabench.data.models import Episode

ALFRED_DATA_ENV = "VOTABENCH_ALFRED_DATA"
SPLIT_DIRS = {"seen": "valid_seen", "unseen": "valid_unseen", "train": "train"}

# ALFRED's constants for the THOR session (gen/constants.py): grid, camera, reach.
GRID_SIZE = 0.25
CAMERA_HEIGHT_OFFSET = 0.75
VISIBILITY_DISTANCE = 1.5
SCREEN_SIZE = 300

_SKILL_LIST = "find, pick up, put down, open, close, turn on, turn off, slice"
_PREFIXES = ("find ", "pick up ", "put down ", "open ", "close ", "turn on ", "turn off ", "slice ", "drop")
# The agent moves the reference makes before each PutObject retry (j = 1..6); j = 0 moves nothing.
_PUT_PERTURBATIONS: tuple[tuple[str, ...], ...] = (
    (),
    ("LookUp", "LookUp"),
    ("LookDown", "LookDown", "LookDown", "LookDown"),
    ("LookUp", "LookUp", "MoveBack"),
    ("MoveAhead", "MoveRight", "MoveRight", "MoveRight", "MoveRight"),
    ("MoveLeft",) * 8,
    ("MoveRight",) * 4,
)
# Moves between the up-to-4 OpenObject tries (thor_connector.py): back, then right, then left twice.
_OPEN_RETRY_MOVES: tuple[tuple[str, ...], ...] = ((), ("MoveBack",), ("MoveRight",), ("MoveLeft", "MoveLeft"))


class AI2ThorUnavailableError(VotabenchError):
    """ai2thor or ALFRED's traj_data is missing; the message says what to install or download."""


def _import_controller() -> Any:
    try:
        from ai2thor.controller import Controller
    except ImportError as e:
        raise AI2ThorUnavailableError(
            f"the ai2thor backend needs the `thor` extra: pip install 'votabench[thor]' "
            f"(ai2thor==2.1.0) and an X display ({e})"
        ) from None
    return Controller


def traj_data_path(episode: Episode, alfred_data: Path) -> Path:
    return alfred_data / SPLIT_DIRS[episode.split] / episode.task / "traj_data.json"


def load_traj_data(episode: Episode, alfred_data: Path | str | None) -> dict[str, Any]:
    """The episode's ALFRED ``traj_data.json`` (initial scene state), with errors that say what to get."""
    root = alfred_data or os.environ.get(ALFRED_DATA_ENV)
    if not root:
        raise AI2ThorUnavailableError(
            "the ai2thor backend needs ALFRED's traj_data (json_2.1.0) for the initial object poses: "
            f"download ALFRED's json_2.1.0 and pass alfred_data=DIR or set {ALFRED_DATA_ENV}=DIR"
        )
    p = traj_data_path(episode, Path(root).expanduser())
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise AI2ThorUnavailableError(
            f"missing traj_data for episode {episode.id}: expected {p} (ALFRED json_2.1.0 layout "
            f"<split>/<task>/traj_data.json under {ALFRED_DATA_ENV})"
        ) from None
    except json.JSONDecodeError as e:
        raise AI2ThorUnavailableError(f"{p}: not valid JSON ({e}); re-download ALFRED's json_2.1.0") from None
    scene = data.get("scene") if isinstance(data, dict) else None
    if not isinstance(scene, dict) or not all(k in scene for k in ("object_poses", "init_action")):
        raise AI2ThorUnavailableError(f"{p}: expected a 'scene' with 'object_poses' and 'init_action'")
    return data


@dataclass
class _Episode:
    episode: Episode
    object_words: tuple[str, ...]
    reachable: list[dict[str, float]] = field(default_factory=list)
    cur_receptacle: str | None = None
    sliced: bool = False  # the reference never resets it across episodes; we keep it per run
    heated: set[str] = field(default_factory=set)
    cooled: set[str] = field(default_factory=set)
    cleaned: set[str] = field(default_factory=set)
    steps: int = 0


class AI2ThorBackend:
    """The Backend protocol on AI2-THOR 2.1.0 (see the module docstring: untested live).

    ``snapshot()``/``restore()`` are not cheap here: a snapshot is the step list, and restore replays
    it from the episode start (THOR has no state copy). The tree-search collector should use the
    symbolic backend.
    """

    name = "ai2thor"

    def __init__(
        self,
        alfred_data: str | Path | None = None,
        x_display: str | None = None,
        quality: str = "MediumCloseFitShadows",
        observation: str = "image",
        controller: Any = None,
        rules: Any = None,
    ) -> None:
        # ``rules`` is accepted for interface parity with the symbolic backend and ignored: here
        # AI2-THOR itself decides what the symbolic rule flags approximate.
        if observation not in ("text", "image", "both", "none"):
            raise ValueError(f"observation must be text, image, both or none, not {observation!r}")
        self.alfred_data = Path(alfred_data).expanduser() if alfred_data else None
        self.observation_mode = observation
        self._x_display = x_display or os.environ.get("DISPLAY", ":0").lstrip(":") or "0"
        self._quality = quality
        self._controller = controller
        self._ep: _Episode | None = None
        self._sliced_run = False
        self._history: list[str] = []

    # ---------------------------------------------------------------------------------- lifecycle

    @property
    def controller(self) -> Any:
        if self._controller is None:
            controller_cls = _import_controller()
            c = controller_cls(quality=self._quality)
            c.start(
                x_display=self._x_display, player_screen_height=SCREEN_SIZE, player_screen_width=SCREEN_SIZE
            )
            self._controller = c
        return self._controller

    def close(self) -> None:
        if self._controller is not None:
            self._controller.stop()
            self._controller = None

    def reset(self, episode: Episode, seed: int = 0) -> Observation:
        traj = load_traj_data(episode, self.alfred_data)  # fail before starting Unity when data is missing
        c = self.controller
        event = c.reset(f"FloorPlan{episode.scene}")
        words = self._object_words(event)  # from the reset event, before restore_scene (as the reference)
        scene = traj["scene"]
        self._do(
            action="Initialize",
            gridSize=GRID_SIZE,
            cameraY=CAMERA_HEIGHT_OFFSET,
            renderImage=True,
            renderDepthImage=False,
            renderClassImage=False,
            renderObjectImage=False,
            visibility_distance=VISIBILITY_DISTANCE,
            makeAgentsVisible=False,
        )
        if scene.get("object_toggles"):
            self._do(action="SetObjectToggles", objectToggles=scene["object_toggles"])
        if scene.get("dirty_and_empty"):
            self._do(action="SetStateOfAllObjects", StateChange="CanBeDirty", forceAction=True)
            self._do(action="SetStateOfAllObjects", StateChange="CanBeFilled", forceAction=False)
        self._do(action="SetObjectPoses", objectPoses=scene["object_poses"])
        self._do(**dict(scene["init_action"]))
        self._ep = _Episode(episode=episode, object_words=words, sliced=self._sliced_run)
        self._ep.reachable = self._reachable_positions()
        self._history = []
        return self._observation("")

    # ---------------------------------------------------------------------------------- protocol

    def step(self, skill_text: str) -> StepResult:
        ep = self._require_episode()
        text = skill_text.strip()
        self._history.append(text)
        ep.steps += 1
        if not text.startswith(("put down ", "open ")):
            ep.cur_receptacle = None  # before the dispatch, invalid steps included (thor_connector.py)
        if not text.startswith(_PREFIXES):
            # The reference asserts here; the session treats "invalid" like that exception.
            message = f"Unsupported step {text!r}: expected a skill ({_SKILL_LIST}) followed by an object"
            return self._result(message, {"reason": "not a skill the evaluator can dispatch"}, "invalid")
        info: dict[str, Any] = {}
        try:
            message = self._dispatch(text, info)
        except _ReferenceRaised as e:
            # The reference's executor raised: the session repeats the previous feedback.
            return self._result(str(e), {"reason": str(e)}, "raised")
        return self._result(message, info)

    def goal_satisfied(self) -> bool:
        return self.goal_report().satisfied

    def goal_report(self) -> GoalReport:
        """ALFRED's goal conditions for the task type (``env/tasks.py``)."""
        ep = self._require_episode()
        conds = _goal_conditions(ep, self._objects(), self._metadata().get("inventoryObjects", []))
        return GoalReport(tuple(GoalCondition(name, ok) for name, ok, _needs in conds))

    def describe(self) -> str:
        md = self._metadata()
        held = [o["objectType"] for o in md.get("inventoryObjects", [])]
        visible = sorted({o["objectType"] for o in md["objects"] if o.get("visible")})
        return f"Holding: {', '.join(held) or 'nothing'}. Visible: {', '.join(visible) or 'nothing'}."

    def snapshot(self) -> Any:
        ep = self._require_episode()
        return (ep.episode, list(self._history))

    def restore(self, snap: Any) -> None:
        episode, steps = snap
        self.reset(episode)
        for s in steps:
            self.step(s)

    # ---------------------------------------------------------------------------------- THOR access

    def _require_episode(self) -> _Episode:
        if self._ep is None:
            raise RuntimeError("AI2ThorBackend.step() before reset()")
        return self._ep

    def _do(self, **action: Any) -> Any:
        return self.controller.step(dict(action))

    def _metadata(self) -> dict[str, Any]:
        return self.controller.last_event.metadata

    def _objects(self) -> list[dict[str, Any]]:
        return self._metadata()["objects"]

    def _ok(self, event: Any) -> bool:
        return bool(event.metadata.get("lastActionSuccess"))

    def _held(self) -> dict[str, Any] | None:
        inv = self._metadata().get("inventoryObjects") or []
        return inv[0] if inv else None

    def _object_words(self, event: Any) -> tuple[str, ...]:
        # Object names ("Apple_3c8e...") rather than types, as the reference's loop does; sorted.
        return prompt_object_words([o["name"].split("_")[0] for o in event.metadata["objects"]])

    def _reachable_positions(self) -> list[dict[str, float]]:
        event = self._do(action="GetReachablePositions")
        md = event.metadata
        return list(md.get("actionReturn") or md.get("reachablePositions") or [])

    def _observation(self, feedback: str) -> Observation:
        ep = self._require_episode()
        image = None
        if self.observation_mode in ("image", "both"):
            frame = getattr(self.controller.last_event, "frame", None)
            if frame is not None:
                from PIL import Image

                image = Image.fromarray(frame)
        text = self.describe() if self.observation_mode in ("text", "both") else None
        return Observation(
            instruction=ep.episode.instruction,
            feedback=feedback,
            object_words=ep.object_words,
            step_index=ep.steps,
            visible_text=text,
            image=image,
        )

    def _result(self, message: str, info: dict[str, Any], outcome: StepOutcome | None = None) -> StepResult:
        if outcome is None:
            outcome = "failed" if message else "success"  # the reference: success = no message
        return StepResult(
            outcome,
            message,
            self._observation(""),
            reason=str(info.get("reason", "")),
            dropped=bool(info.get("dropped")),
            put_fallback=info.get("put_fallback"),
        )

    # ---------------------------------------------------------------------- skills (thor_connector.py)

    def _dispatch(self, text: str, info: dict[str, Any]) -> str:
        ep = self._require_episode()
        if text.startswith("find "):
            word = text.replace("find a ", "").replace("find an ", "").replace("find ", "")
            ep.cur_receptacle = word  # set even if the find fails (thor_connector.py)
            return self._find(ithor_name(word))
        if text.startswith("pick up "):
            return self._pick(ithor_name(_strip_verb(text, "pick up")))
        if text.startswith("put down "):
            if ep.cur_receptacle is None:
                message = self._drop()
                info["dropped"] = not message
                return message
            message = self._put(ithor_name(ep.cur_receptacle))
            if len(message) > 16:  # the reference's fallback: a long failure message means drop
                info["put_fallback"] = message
                drop_message = self._drop()
                info["dropped"] = not drop_message
                return drop_message
            return message
        if text.startswith("open "):
            return self._open(ithor_name(_strip_verb(text, "open")))
        if text.startswith("close "):
            return self._close(ithor_name(_strip_verb(text, "close")))
        if text.startswith("turn on "):
            return self._toggle(ithor_name(_strip_verb(text, "turn on")), on=True)
        if text.startswith("turn off "):
            return self._toggle(ithor_name(_strip_verb(text, "turn off")), on=False)
        if text.startswith("slice "):
            ep.sliced = self._sliced_run = True  # set whether or not the slice succeeds (thor_connector.py)
            return self._slice(ithor_name(_strip_verb(text, "slice")))
        return self._drop()  # "drop": implemented by the reference, not in the Action List

    def _candidates(
        self,
        name: str,
        *,
        pickupable: bool = False,
        toggleable: bool = False,
        inherited: bool = False,
        exclude: str | None = None,
        prefer_visible: bool = False,
        prefer_sliced: bool = False,
    ) -> list[dict[str, Any]]:
        """Instances whose id prefix is ``name`` (any case), best reference score first."""
        objs = self._objects()
        by_id = {o["objectId"]: o for o in objs}
        scored = []
        for o in objs:
            oid = o["objectId"]
            if oid.split("|")[0].casefold() != name.casefold() or oid == exclude:
                continue
            if (pickupable and not o.get("pickupable")) or (toggleable and not o.get("toggleable")):
                continue
            if inherited and len(oid.split("|")) != 5:
                continue
            score = float(o.get("distance", 0.0))
            parents = [by_id.get(p) for p in o.get("parentReceptacles") or []]
            if any(p is not None and p.get("openable") and not p.get("isOpen") for p in parents):
                score += 100000
            if o["objectType"] == "StoveBurner" and o.get("receptacleObjectIds"):
                score += 10000
            if prefer_visible and not o.get("visible"):
                score += 1000
            if prefer_sliced and "_Slice" in o.get("name", ""):
                score -= 100
            scored.append((score, oid, o))
        return [o for _, _, o in sorted(scored, key=lambda t: (t[0], t[1]))]  # plain argmin (the [rec])

    def _find(self, name: str) -> str:
        ep = self._require_episode()
        cands = self._candidates(name, prefer_visible=True, prefer_sliced=ep.sliced)
        if not cands:
            return f"Cannot find {name}"
        obj = cands[0]
        if obj.get("visible") and float(obj.get("distance", 99.0)) < 1.0:
            return ""
        target = obj["position"]
        agent_y = self._metadata()["agent"]["position"]["y"]
        nearest = sorted(
            ep.reachable, key=lambda p: (p["x"] - target["x"]) ** 2 + (p["z"] - target["z"]) ** 2
        )
        if obj["objectType"] in ("Fridge", "Microwave"):
            # Doors: the first 10 tries only from points in front of the door, then the nearest ones.
            tries = [p for p in nearest if _in_front_of(obj, p)][:10] + nearest[:10]
        else:
            tries = nearest[:20]
        for p in tries:
            dx, dz = target["x"] - p["x"], target["z"] - p["z"]
            yaw = math.degrees(math.atan2(dx, dz)) % 360
            pitch = math.degrees(math.atan2(agent_y + CAMERA_HEIGHT_OFFSET - target["y"], math.hypot(dx, dz)))
            event = self._do(
                action="TeleportFull", x=p["x"], y=agent_y, z=p["z"], rotation=yaw, horizon=0.9 * pitch
            )
            if self._ok(event):
                return ""
        return f"Cannot move to {name}"

    def _pick(self, name: str) -> str:
        ep = self._require_episode()
        cands = self._candidates(name, pickupable=True, prefer_visible=True, prefer_sliced=ep.sliced)
        if not cands:
            return f"Cannot find {name} to pick up"
        obj = cands[0]
        hidden_in = obj.get("parentReceptacles") if not obj.get("visible") else None
        event = self._do(action="PickupObject", objectId=obj["objectId"], forceAction=False)
        if self._ok(event):
            return ""
        if hidden_in:  # set before the attempt in the reference, kept when the attempt fails
            return f"{name} is not visible because it is in {hidden_in[0].split('|')[0]}"
        held = self._held()
        return (
            "Robot is not holding any object"
            if held is None
            else f"Robot is currently holding {held['objectType']}"
        )

    def _put(self, recep: str) -> str:
        held = self._held()
        if held is None:
            return "Robot is not holding any object"
        message = ""
        last: str | None = None
        for k in range(2):
            for moves in _PUT_PERTURBATIONS:
                for inherited in (False, True):
                    cands = self._candidates(recep, inherited=inherited, exclude=last if k == 1 else None)
                    if not cands:
                        message = f"Cannot find {recep}"
                        continue
                    target = cands[0]["objectId"]
                    last = target
                    for move in moves:
                        self._do(action=move)
                    event = self._do(
                        action="PutObject",
                        objectId=held["objectId"],
                        receptacleObjectId=target,
                        forceAction=True,
                        placeStationary=True,
                    )
                    if self._ok(event):
                        return ""
                    message = f"Putting the object on {recep} failed"
        return message

    def _drop(self) -> str:
        if self._held() is None:
            return "Robot is not holding any object"
        event = self._do(action="DropHandObject", forceAction=True)
        return "" if self._ok(event) else "Drop action failed"

    def _open(self, name: str) -> str:
        cands = self._candidates(name)
        if not cands:
            return f"Cannot find {name} to open"
        for moves in _OPEN_RETRY_MOVES:
            for move in moves:
                self._do(action=move)
            if self._ok(self._do(action="OpenObject", objectId=cands[0]["objectId"])):
                return ""
        return "Open action failed"

    def _close(self, name: str) -> str:
        cands = self._candidates(name)
        if not cands:
            return f"Cannot find {name} to close"
        oid = cands[0]["objectId"]
        if not self._ok(self._do(action="CloseObject", objectId=oid)):
            return "Close action failed"
        if "Fridge" in oid:  # thor_env.py: contents of the first Fridge count as cooled
            self._require_episode().cooled |= set(_first_contents(self._objects(), "Fridge"))
        return ""

    def _toggle(self, name: str, *, on: bool) -> str:
        verb = "on" if on else "off"
        cands = self._candidates(name, toggleable=True)
        if not cands:
            return f"Cannot find {name} to turn {verb}"
        oid = cands[0]["objectId"]
        event = self._do(action="ToggleObjectOn" if on else "ToggleObjectOff", objectId=oid)
        if not self._ok(event):
            return f"Turn {verb} action failed"
        if on and "Microwave" in oid:
            self._require_episode().heated |= set(_first_contents(self._objects(), "Microwave"))
        if on and "Faucet" in oid:
            basin = _closest_visible(self._objects(), "SinkBasin", cands[0]["position"])
            if basin is None:  # ALFRED raises "No closest SinkBasin found!" here (``thor_env.py``)
                raise _ReferenceRaised("No closest SinkBasin found!")
            self._require_episode().cleaned |= set(basin.get("receptacleObjectIds") or [])
        return ""

    def _slice(self, name: str) -> str:
        cands = self._candidates(name)
        if not cands:
            return f"Cannot find {name} to slice"
        return (
            ""
            if self._ok(self._do(action="SliceObject", objectId=cands[0]["objectId"]))
            else "Slice action failed"
        )


class _ReferenceRaised(Exception):
    """Where the reference's executor raises; the step becomes a 'raised' result."""


def _strip_verb(text: str, verb: str) -> str:
    return text.replace(f"{verb} the ", "").replace(f"{verb} ", "")


def _in_front_of(obj: dict[str, Any], p: dict[str, float]) -> bool:
    """Within ±20° of the direction the object's door faces (its local +z)."""
    yaw = math.radians(float(obj.get("rotation", {}).get("y", 0.0)))
    fx, fz = math.sin(yaw), math.cos(yaw)
    dx, dz = p["x"] - obj["position"]["x"], p["z"] - obj["position"]["z"]
    norm = math.hypot(dx, dz) or 1.0
    cos = (fx * dx + fz * dz) / norm
    return cos >= math.cos(math.radians(20))


def _first_contents(objs: Iterable[dict[str, Any]], name: str) -> list[str]:
    for o in objs:
        if name in o["objectId"]:
            return list(o.get("receptacleObjectIds") or [])
    return []


def _closest_visible(objs: list[dict[str, Any]], name: str, near: dict[str, float]) -> dict[str, Any] | None:
    cands = [o for o in objs if name in o["objectId"] and o.get("visible")]
    if not cands:
        return None
    return min(cands, key=lambda o: sum((o["position"][a] - near[a]) ** 2 for a in ("x", "y", "z")))


def _a(obj_type: str | None) -> str:
    return a_an(natural_word(obj_type or ""))


def _goal_conditions(
    ep: _Episode, objs: list[dict[str, Any]], inventory: list[dict[str, Any]]
) -> list[tuple[str, bool, str]]:
    """ALFRED's goal conditions (``env/tasks.py``) with its substring matching."""
    g = ep.episode.goal
    target = g.object_target
    P = [o for o in objs if target in o["objectId"] and o.get("pickupable")]
    R = [o for o in objs if g.parent and g.parent in o["objectId"] and o.get("receptacle")]
    in_r = {p["objectId"] for p in P if any(p["objectId"] in (r.get("receptacleObjectIds") or []) for r in R)}
    out: list[tuple[str, bool, str]] = []
    if g.sliced:
        out.append(("slice exists", any("Sliced" in p["objectId"] for p in P), f"{_a(target)} exists"))
    tt = ep.episode.task_type
    if tt == "look_at_obj_in_light":
        held = inventory[0]["objectId"] if inventory else None
        out.append(("holding object", held in {p["objectId"] for p in P}, f"holding {_a(target)}"))
        lamp_on = any(
            g.toggle
            and g.toggle in o["objectId"]
            and o.get("toggleable")
            and o.get("isToggled")
            and o.get("visible")
            for o in objs
        )
        out.append(("lamp on and visible", lamp_on, f"{_a(g.toggle)} is on and visible"))
    elif tt == "pick_and_place_simple":
        out.append(("object in receptacle", bool(in_r), f"{_a(target)} in {_a(g.parent)}"))
    elif tt == "pick_and_place_with_movable_recep":
        M = [o for o in objs if g.mrecep and g.mrecep in o["objectId"] and o.get("pickupable")]
        r_ids = {r["objectId"] for r in R}

        def contains_p(m: dict[str, Any]) -> bool:
            return any(p["objectId"] in (m.get("receptacleObjectIds") or []) for p in P)

        out.append(
            ("object in movable receptacle", any(contains_p(m) for m in M), f"{_a(target)} in {_a(g.mrecep)}")
        )
        out.append(
            (
                "movable receptacle in receptacle",
                any(m["objectId"] in (r.get("receptacleObjectIds") or []) for m in M for r in R),
                f"{_a(g.mrecep)} in {_a(g.parent)}",
            )
        )
        out.append(
            (
                "same movable receptacle holds object and stands in receptacle",
                any(contains_p(m) and r_ids & set(m.get("parentReceptacles") or []) for m in M),
                f"one {natural_word(g.mrecep or '')} with the {natural_word(target)}, "
                f"standing in {_a(g.parent)}",
            )
        )
    else:
        state = {
            "pick_heat_then_place_in_recep": ("heated", ep.heated),
            "pick_cool_then_place_in_recep": ("cooled", ep.cooled),
            "pick_clean_then_place_in_recep": ("cleaned", ep.cleaned),
        }[tt]
        done = {p["objectId"] for p in P if p["objectId"] in state[1]}
        out.append(("object in receptacle", bool(in_r), f"{_a(target)} in {_a(g.parent)}"))
        out.append((f"object {state[0]}", bool(done), f"{_a(target)} {state[0]}"))
        out.append(
            (f"same object {state[0]} and placed", bool(done & in_r), f"one {natural_word(target)} both")
        )
    return out
