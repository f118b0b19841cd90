"""The growing arrays of a world under construction (objects, places), frozen into a :class:`Layout`.

Both the sampler (:mod:`~votabench.world.layout`) and layout files (:mod:`~votabench.world.layout_file`)
build worlds through :class:`Builder`; :func:`freeze_layout` derives the lookup tables every world needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

from votabench.world import facts
from votabench.world.state import (
    ABSENT,
    INHERITED,
    IS_SLICE,
    IS_STATIC,
    OPENABLE,
    PICKUP,
    RECEPTACLE,
    SLICEABLE,
    STATIC,
    TOGGLEABLE,
    Layout,
)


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


def make_id(obj_type: str, x: float, y: float, z: float) -> str:
    return f"{obj_type}|{x:+06.2f}|{y:+06.2f}|{z:+06.2f}"


@dataclass
class Builder:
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
    def empty(cls) -> Builder:
        return cls([], [], [], [], [], [], [], [])

    def copy(self) -> Builder:
        # Every list field copied (a field added later is copied too); n_base is kept by replace.
        lists: dict[str, Any] = {
            f: list(getattr(self, f)) for f in self.__dataclass_fields__ if f != "n_base"
        }
        return replace(self, **lists)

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


def freeze_layout(
    b: Builder,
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
