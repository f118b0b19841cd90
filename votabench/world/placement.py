"""Where a movable object goes when nothing pins it: a compatible static receptacle, or the floor.

Shared by the free sampler (:mod:`~votabench.world.layout`) and the plan-consistent placement of
:mod:`~votabench.world.planfit`. Randomness comes from the caller's seeded RNG; every choice draws from
lists in a fixed order (never from sets), so the same RNG state gives the same placement everywhere.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

from votabench.world import facts
from votabench.world.builder import Builder
from votabench.world.state import IS_STATIC, OPENABLE, RECEPTACLE, floor_at


def _free_hosts(b: Builder) -> list[int]:
    return [i for i in range(len(b.types)) if b.flags[i] & IS_STATIC and b.flags[i] & RECEPTACLE]


def _reachable_hosts(b: Builder) -> list[int]:
    return [i for i in _free_hosts(b) if not b.flags[i] & OPENABLE]


class Hosts:
    """The static receptacles of a world, grouped once per build (host choice is the sampler's hot loop)."""

    def __init__(self, b: Builder) -> None:
        self.free = _free_hosts(b)
        self.reachable = _reachable_hosts(b)
        by_type: dict[str, list[int]] = {}
        for h in self.free:
            by_type.setdefault(b.types[h], []).append(h)
        self.by_type = by_type
        self.types = sorted(by_type)


def _choose_host(rng: random.Random, obj_type: str, hosts: Hosts, avoid: frozenset[int] = frozenset()) -> int:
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


def place_free_into(
    loc: list[int],
    b: Builder,
    rng: random.Random,
    i: int,
    hosts: Hosts,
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
