"""Layout files: a world as JSON (objects, places, the state) and back, exactly (a user-pinned initial
state: the ``layout=`` of the backend's ``reset``)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from votabench.errors import DataIntegrityError
from votabench.validate import validated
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


class _Strict(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)


class _In(_Strict):
    in_: str = Field(alias="in")


class _Static(_Strict):
    static: int


class _Floor(_Strict):
    floor: int


class LayoutObject(_Strict):
    id: str
    type: str
    where: Literal["held", "absent"] | _In | _Static | _Floor
    open: bool = False
    on: bool = False
    jitter: float = 0.0

    @field_validator("where", mode="before")
    @classmethod
    def _where(cls, w: Any, info: ValidationInfo) -> Any:
        if w in ("held", "absent") or (isinstance(w, dict) and {"in", "static", "floor"} & set(w)):
            return w
        raise ValueError(f"object {info.data.get('id')}: bad 'where' {w!r}")


class LayoutPlace(_Strict):
    x: float
    z: float
    object: str | None = None


class LayoutFile(_Strict):
    """The layout file's shape (what :func:`world_to_dict` writes); references between its parts are
    checked here too, so a bad file is one line naming the field."""

    format: int
    scene: int
    object_words: tuple[str, ...] = ()
    places: list[LayoutPlace]
    start: int
    agent: int
    objects: list[LayoutObject]

    @model_validator(mode="after")
    def _references(self) -> LayoutFile:
        ids = [o.id for o in self.objects]
        if len(set(ids)) != len(ids):
            raise ValueError("duplicate object ids")
        known = set(ids)
        for o in self.objects:
            if isinstance(o.where, _In) and o.where.in_ not in known:
                raise ValueError(f"object {o.id}: 'in' names no object {o.where.in_!r}")
        for k, p in enumerate(self.places):
            if p.object and p.object not in known:
                raise ValueError(f"place {k}: 'object' names no object {p.object!r}")
        return self


def world_from_dict(d: dict[str, Any]) -> InitialWorld:
    """Rebuild a world written by :func:`world_to_dict` (a user-pinned initial state)."""
    if not isinstance(d, dict):
        raise DataIntegrityError(f"layout file is malformed: a JSON object is needed, got {type(d).__name__}")
    if d.get("format") != LAYOUT_FORMAT:  # before the shape: another format has another shape
        got = d.get("format")
        raise DataIntegrityError(
            f"layout file is malformed: unsupported layout format {got!r} (expected {LAYOUT_FORMAT})"
        )
    f = validated(LayoutFile, DataIntegrityError, "layout file is malformed: ", **d)
    try:
        return _build(f)
    except (KeyError, TypeError, ValueError, IndexError) as e:  # a world the builder refuses
        raise DataIntegrityError(f"layout file is malformed: {e}") from None


def _build(f: LayoutFile) -> InitialWorld:
    objs = f.objects
    index = {o.id: k for k, o in enumerate(objs)}
    b = Builder.empty()
    for p in f.places:
        b.add_place((p.x, p.z))
    loc: list[int] = []
    bits: list[int] = []
    for o in objs:
        w = o.where
        static = isinstance(w, _Static)
        b.add_object(o.type, o.id, static=static, home=w.static if isinstance(w, _Static) else -1)
        if isinstance(w, _Static):
            loc.append(STATIC)
        elif w == "held":
            loc.append(HELD)
        elif w == "absent":
            loc.append(ABSENT)
        elif isinstance(w, _In):
            loc.append(index[w.in_])
        else:
            loc.append(floor_at(w.floor))
        bits.append((OPEN if o.open else 0) | (ON if o.on else 0))
    for k, p in enumerate(f.places):
        b.place_object[k] = index[p.object] if p.object else -1
    slices: dict[int, list[int]] = {}
    for k, o in enumerate(objs):
        if o.type in facts.SLICED_TO_PARENT and o.id.count("|") == 4:
            parent = index.get(o.id.rsplit("|", 1)[0])
            if parent is not None:
                slices.setdefault(parent, []).append(k)
    lay = freeze_layout(
        b,
        [o.id for o in objs],
        {k: tuple(v) for k, v in slices.items()},
        f.scene,
        f.object_words,
        f.start,
        [o.jitter for o in objs],
    )
    return InitialWorld(lay, tuple(loc), tuple(bits), f.agent)
