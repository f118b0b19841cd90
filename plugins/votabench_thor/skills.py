"""The reference evaluator's eight skills on AI2-THOR (SEMANTICS §C.3, §D), with its exact messages (§D.8).

Step texts are parsed by the core's :func:`votabench.world.skills.parse_step` (the reference's prefix
dispatch, article stripping and capwords mapping), so both backends read a step the same way; outcomes are
the core's :class:`~votabench.world.skills.Outcome`. What the symbolic world approximates (reach,
visibility, fit, where a dropped object lands) is AI2-THOR's decision here: a skill sends the reference's
THOR actions and reads ``lastActionSuccess``. Two evaluator rules are applied on top of THOR:
``Rules.drop_fallback`` (§D.3) and ``Rules.slice_requires_knife`` (§D.6, checked before ``SliceObject``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from votabench.world import facts
from votabench.world.rules import Rules
from votabench.world.skills import SKILLS, Outcome, ParsedStep, parse_step
from votabench_thor.controller import AGENT_HEIGHT, CAMERA_HEIGHT_OFFSET, ReferenceRaised, ThorSession

# The agent moves the reference makes before each PutObject retry (§D.3, j = 1..6); j = 0 moves nothing.
PUT_PERTURBATIONS: tuple[tuple[dict[str, Any], ...], ...] = (
    (),
    ({"action": "LookUp"},) * 2,
    ({"action": "LookDown"},) * 4,
    ({"action": "LookUp"}, {"action": "LookUp"}, {"action": "MoveBack"}),
    ({"action": "MoveAhead"}, *({"action": "MoveRight"},) * 4),
    ({"action": "MoveLeft"},) * 8,
    (*({"action": "MoveRight"},) * 4, {"action": "RotateHand", "x": 40}),
)
# Moves after each failed OpenObject try (§D.4): back, then back and right, then left twice.
OPEN_RETRY_MOVES: tuple[tuple[str, ...], ...] = (
    ("MoveBack",),
    ("MoveBack", "MoveRight"),
    ("MoveLeft",) * 2,
    (),
)
# ``find`` tries this many reachable positions; the first half for a door only from in front of it (§D.1).
TELEPORT_TRIES = 20
_DOOR_TRIES = 10
_SIMULATOR = "simulator"  # category of a failure AI2-THOR decided (its errorMessage is the reason)


@dataclass
class SkillState:
    """The reference connector's per-episode memory (§D.0)."""

    cur_receptacle: str | None = None  # raw word of the last `find`, the put-down target
    sliced: bool = False  # set by any `slice` step: find / pick up then prefer slices


class ThorSkills:
    """Runs step texts on a :class:`ThorSession` with the reference's rules."""

    def __init__(self, session: ThorSession, rules: Rules) -> None:
        self.session = session
        self.rules = rules
        self.state = SkillState()

    def reset(self) -> None:
        self.state = SkillState()

    # ------------------------------------------------------------------------------------ dispatch
    def execute(self, text: str) -> Outcome:
        """Run one step text; never raises on any text (the reference's exceptions become outcomes)."""
        st = self.state
        if not (isinstance(text, str) and text.startswith(("put down ", "open "))):
            st.cur_receptacle = None  # before the dispatch, invalid steps included (§D.0)
        step = parse_step(text)
        if step is None:
            shown = text if isinstance(text, str) else repr(text)
            return Outcome(
                False,
                f"Unsupported step {shown!r}: expected a skill ({', '.join(SKILLS)}) followed by an object",
                category="invalid",
                reason="not a skill the evaluator can dispatch",
                exception=True,
            )
        if step.skill == "slice":
            st.sliced = True  # whether or not the slice succeeds (§D.6)
        try:
            return _SKILLS[step.skill](self, step)
        except ReferenceRaised as e:
            return Outcome(
                False,
                str(e),
                step.skill,
                step.name or None,
                "exception",
                "the reference's env raised here",
                True,
            )

    # ----------------------------------------------------------------------------------- selection
    def candidates(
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
        """``get_obj_id_from_name``: objects whose id prefix is ``name`` (any case), best score first.

        Score = THOR distance + penalties (§D.0), as a plain argmin (the [rec]); ties keep metadata order.
        """
        objs = self.session.objects()
        by_id = {o["objectId"]: o for o in objs}
        folded = name.casefold()
        scored: list[tuple[float, int, dict[str, Any]]] = []
        for k, o in enumerate(objs):
            oid = o["objectId"]
            if oid == exclude or oid.split("|")[0].casefold() != folded:
                continue
            if (pickupable and not o.get("pickupable")) or (toggleable and not o.get("toggleable")):
                continue
            if inherited and len(oid.split("|")) != 5:
                continue
            score = float(o.get("distance", 0.0))
            parents = [by_id.get(p) for p in o.get("parentReceptacles") or ()]
            if any(p is not None and p.get("openable") and not p.get("isOpen") for p in parents):
                score += 100000
            if folded == "stoveburner" and o.get("receptacleObjectIds"):
                score += 10000
            if prefer_visible and not o.get("visible"):
                score += 1000
            if prefer_sliced and "_Slice" in str(o.get("name", "")):
                score -= 100
            scored.append((score, k, o))
        scored.sort(key=lambda t: (t[0], t[1]))
        return [o for _, _, o in scored]

    def _missing(self, name: str, verb: str, filtered: bool = False) -> Outcome:
        """``Cannot find {T} to {verb}``: nothing of that name, or (``filtered``) none that affords it."""
        exists = filtered and bool(self.candidates(name))
        return Outcome(
            False,
            f"Cannot find {name} to {verb}",
            verb,
            name,
            "affordance" if exists else "unknown_object",
            f"{name} cannot be used to {verb}" if exists else f"no {name} in this scene",
        )

    def _empty_hand(self, message: str, skill: str, name: str | None) -> Outcome:
        return Outcome(False, message, skill, name, "dependency", "the hand is empty")

    def _refused(self, message: str, skill: str, name: str | None, action: str) -> Outcome:
        err = str(self.session.metadata.get("errorMessage") or "").strip()
        reason = f"AI2-THOR refused {action}" + (f": {err}" if err else "")
        return Outcome(False, message, skill, name, _SIMULATOR, reason)

    # -------------------------------------------------------------------------------------- skills
    def find(self, step: ParsedStep) -> Outcome:
        """``nav_obj`` (§D.1): teleport to a reachable position near the chosen instance, facing it."""
        T = step.name
        self.state.cur_receptacle = step.word  # set even if the find fails (§D.0)
        cands = self.candidates(T, prefer_visible=True, prefer_sliced=self.state.sliced)
        if not cands:
            return Outcome(False, f"Cannot find {T}", "find", T, "unknown_object", f"no {T} in this scene")
        obj = cands[0]
        if obj.get("visible") and float(obj.get("distance", math.inf)) < 1.0:
            return Outcome(True, "", "find", T)  # already visible and close: no movement
        loc = obj["position"]
        target = (float(loc["x"]), float(loc["y"]), float(loc["z"]))
        nearest = sorted(
            self.session.reachable,
            key=lambda p: math.dist((float(p["x"]), float(p.get("y", AGENT_HEIGHT)), float(p["z"])), target),
        )
        door = T if T in ("Fridge", "Microwave") else None
        obj_yaw = float((obj.get("rotation") or {}).get("y", 0.0))
        nth = 0
        for i in range(TELEPORT_TRIES):
            nth += 1
            if door and i == _DOOR_TRIES:
                nth -= _DOOR_TRIES  # the second half retries the nearest positions without the door test
            if nth > len(nearest):
                continue
            p = nearest[nth - 1]
            dx, dz = target[0] - float(p["x"]), target[2] - float(p["z"])
            yaw = math.degrees(math.atan2(dx, dz)) % 360
            if door and i < _DOOR_TRIES and not _faces_door(door, yaw, obj_yaw):
                continue
            pitch = math.degrees(
                math.atan2(AGENT_HEIGHT + CAMERA_HEIGHT_OFFSET - target[1], math.hypot(dx, dz))
            )
            md = self.session.step(
                "TeleportFull",
                x=float(p["x"]),
                y=AGENT_HEIGHT,
                z=float(p["z"]),
                rotation=yaw,
                horizon=0.9 * pitch,
            )
            if md.get("lastActionSuccess"):
                return Outcome(True, "", "find", T)
        return self._refused(f"Cannot move to {T}", "find", T, "TeleportFull")

    def pick(self, step: ParsedStep) -> Outcome:
        """``pick`` (§D.2)."""
        T = step.name
        cands = self.candidates(T, pickupable=True, prefer_visible=True, prefer_sliced=self.state.sliced)
        if not cands:
            return self._missing(T, "pick up", filtered=True)
        obj = cands[0]
        parents = obj.get("parentReceptacles") or []
        hidden = not obj.get("visible") and len(parents) > 0
        md = self.session.step("PickupObject", objectId=obj["objectId"], forceAction=False)
        if md.get("lastActionSuccess"):
            return Outcome(True, "", "pick up", T)
        held = self.session.held()
        if hidden:  # set before the attempt in the reference, kept when the attempt fails
            message = f"{T} is not visible because it is in {parents[0].split('|')[0]}"
        elif held is not None:
            return Outcome(
                False,
                f"Robot is currently holding {held['objectType']}",
                "pick up",
                T,
                "dependency",
                "the hand is full",
            )
        else:
            message = "Robot is not holding any object"  # THOR refused: too far, not in view, blocked
        return self._refused(message, "pick up", T, "PickupObject")

    def put_down(self, step: ParsedStep) -> Outcome:
        """``put down`` (§D.3): the held object into the last `find` target, with the drop fallback."""
        if self.state.cur_receptacle is None:  # no `find` right before: the reference drops
            return self._drop_outcome("put down", None, dropped=True)
        R = facts.ithor_name(self.state.cur_receptacle)
        message = self._put(R)
        if not message:
            return Outcome(True, "", "put down", R)
        if self.session.held() is None:
            failed = self._empty_hand(message, "put down", R)
        else:
            failed = self._refused(message, "put down", R, "PutObject")
        if self.rules.drop_fallback and len(message) > 16:  # the reference's test: a long message means drop
            out = self._drop_outcome("put down", R, dropped=True)
            if out.success:
                reason = f"put failed ({failed.reason}); the object was dropped here"
                return Outcome(True, "", "put down", R, "ok", reason, dropped=True, put_fallback=message)
            return out
        return failed

    def _put(self, recep: str) -> str:
        held = self.session.held()
        if held is None:
            return "Robot is not holding any object"
        message = ""
        last: str | None = None
        exclude: str | None = None
        for k in range(2):  # the nearest instance, then the next nearest
            if k == 1:
                exclude = last  # fixed for the whole second round: the last instance tried in the first
            for moves in PUT_PERTURBATIONS:
                for inherited in (False, True):  # any instance, then only 5-part ones (basins)
                    cands = self.candidates(recep, inherited=inherited, exclude=exclude)
                    if not cands:
                        message = f"Cannot find {recep}"
                        continue
                    target = cands[0]["objectId"]
                    for move in moves:
                        self.session.step(**move)
                    md = self.session.step(
                        "PutObject", objectId=held["objectId"], receptacleObjectId=target, forceAction=True
                    )
                    last = target
                    if md.get("lastActionSuccess"):
                        return ""
                    message = f"Putting the object on {recep} failed"
        return message

    def _drop_outcome(self, skill: str, name: str | None, dropped: bool = False) -> Outcome:
        """``drop``: ``DropHandObject(forceAction=True)``; the object falls where THOR lets it."""
        md = self.session.step("DropHandObject", forceAction=True)
        if md.get("lastActionSuccess"):
            return Outcome(True, "", skill, name, dropped=dropped)
        if not md.get("inventoryObjects"):
            return self._empty_hand("Robot is not holding any object", skill, name)
        return self._refused("Drop action failed", skill, name, "DropHandObject")

    def drop(self, step: ParsedStep) -> Outcome:
        return self._drop_outcome("drop", None)

    def open(self, step: ParsedStep) -> Outcome:
        """``open`` (§D.4): up to 4 tries, moving between them to free the door."""
        T = step.name
        cands = self.candidates(T)
        if not cands:
            return self._missing(T, "open")
        oid = cands[0]["objectId"]
        for moves in OPEN_RETRY_MOVES:
            if self.session.step("OpenObject", objectId=oid).get("lastActionSuccess"):
                return Outcome(True, "", "open", T)
            refused = self._refused("Open action failed", "open", T, "OpenObject")
            for move in moves:
                self.session.step(move)
        return refused  # the last try's refusal (every try runs: OPEN_RETRY_MOVES is not empty)

    def close(self, step: ParsedStep) -> Outcome:
        T = step.name
        cands = self.candidates(T)
        if not cands:
            return self._missing(T, "close")
        if self.session.step("CloseObject", objectId=cands[0]["objectId"]).get("lastActionSuccess"):
            return Outcome(True, "", "close", T)
        return self._refused("Close action failed", "close", T, "CloseObject")

    def _toggle(self, step: ParsedStep, on: bool) -> Outcome:
        T = step.name
        verb = "turn on" if on else "turn off"
        cands = self.candidates(T, toggleable=True)
        if not cands:
            return self._missing(T, verb, filtered=True)
        action = "ToggleObjectOn" if on else "ToggleObjectOff"
        if self.session.step(action, objectId=cands[0]["objectId"]).get("lastActionSuccess"):
            return Outcome(True, "", verb, T)
        return self._refused(f"Turn {'on' if on else 'off'} action failed", verb, T, action)

    def turn_on(self, step: ParsedStep) -> Outcome:
        return self._toggle(step, True)

    def turn_off(self, step: ParsedStep) -> Outcome:
        return self._toggle(step, False)

    def slice(self, step: ParsedStep) -> Outcome:
        """``slice`` (§D.6): the nearest instance, no sliceable filter; the knife only under the rule."""
        T = step.name
        cands = self.candidates(T)
        if not cands:
            return self._missing(T, "slice")
        if self.rules.slice_requires_knife:
            held = self.session.held()
            if held is None or held.get("objectType") not in facts.KNIVES:
                return Outcome(
                    False, "Slice action failed", "slice", T, "dependency", "slicing needs a knife in hand"
                )
        if self.session.step("SliceObject", objectId=cands[0]["objectId"]).get("lastActionSuccess"):
            return Outcome(True, "", "slice", T)
        return self._refused("Slice action failed", "slice", T, "SliceObject")


_SKILLS = {
    "find": ThorSkills.find,
    "pick up": ThorSkills.pick,
    "put down": ThorSkills.put_down,
    "open": ThorSkills.open,
    "close": ThorSkills.close,
    "turn on": ThorSkills.turn_on,
    "turn off": ThorSkills.turn_off,
    "slice": ThorSkills.slice,
    "drop": ThorSkills.drop,
}


def _faces_door(door: str, yaw: float, obj_yaw: float) -> bool:
    """The reference's test that a position stands in front of a fridge or microwave door (§D.1)."""
    d = abs((yaw - obj_yaw + 180.0) % 360.0 - 180.0)  # angle between the two headings, in [0, 180]
    if door == "Fridge":
        return 70.0 < d < 110.0
    return d < 20.0 or d > 160.0
