"""Layout files: a world as JSON (objects, places, the state) and back, exactly (a user-pinned initial
state: the ``layout=`` of the backend's ``reset``)."""

from __future__ import annotations

from typing import Any

from votabench.errors import DataIntegrityError
from votabench.world import facts
from votabench.world.builder import Builder, freeze_layout
from votabench.world.layout import InitialWorld
from votabench.world.state import ABSENT, FLOOR_BASE, HELD, ON, OPEN, STATIC, WorldState, floor_at

LAYOUT_FORMAT = 1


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
    try:
        if d.get("format") != LAYOUT_FORMAT:
            raise ValueError(f"unsupported layout format {d.get('format')!r} (expected {LAYOUT_FORMAT})")
        objs = d["objects"]
        index = {o["id"]: k for k, o in enumerate(objs)}
        if len(index) != len(objs):
            raise ValueError("duplicate object ids")
        b = Builder.empty()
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
        lay = freeze_layout(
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
