"""Make a valid episode's start state agree with its upstream expert plan (rules P1-P5, docs/semantics.md).

The plan is dry-run through the real skills on a copy of the world whose plan-mentioned objects are not
yet placed; a hook places each at its first mention and fixes the initial open/on state of the first
instance each open/close/turn on/turn off acts on. Placements respect the goal guard (G1: a target never
starts in the goal's receptacle). Only the resulting start state leaves this module.
"""

from __future__ import annotations

import random
from typing import TYPE_CHECKING

from votabench.world import facts
from votabench.world.placement import floor_spot
from votabench.world.skills import ParsedStep, execute, select
from votabench.world.state import (
    ABSENT,
    FLOOR_BASE,
    IS_STATIC,
    ON,
    OPEN,
    OPENABLE,
    RECEPTACLE,
    Layout,
    WorldState,
    floor_at,
)

if TYPE_CHECKING:
    from votabench.world.goal_guard import GoalGuard
    from votabench.world.rules import Rules


class _Fitter:
    def __init__(
        self,
        layout: Layout,
        loc: list[int],
        bits: list[int],
        agent: int,
        lazy: list[int],
        rng: random.Random,
        reachable: list[int],
        hints: dict[str, tuple[str, ...]],
        guard: GoalGuard | None,
    ) -> None:
        self.layout = layout
        self.guard = guard
        self.init_loc = list(loc)
        self.init_bits = list(bits)
        self.agent0 = agent
        self.unplaced = dict.fromkeys(lazy)  # ordered set
        self.rng = rng
        self.reachable = reachable
        self.hints = hints
        self.touched: set[int] = set()
        self.just_opened = -1  # the instance the previous step opened, if it was an `open`
        self.prev_opened = -1
        self.found_any = False

    def before(self, state: WorldState, step: ParsedStep) -> None:
        self.prev_opened, self.just_opened = self.just_opened, -1
        if step.skill == "drop":
            return
        if step.skill == "put down":
            self._put_target_open(state)
            return
        lay = self.layout
        if step.skill == "find":
            self.found_any = True
        for i in lay.by_name.get(step.name.casefold(), ()):
            if i in self.unplaced:
                self._place(state, i)
        if step.skill in ("open", "close", "turn on", "turn off"):
            i = select(state, step.name, toggleable=step.skill.startswith("turn"))
            if i >= 0 and i not in self.touched:
                self.touched.add(i)  # P4: the first such step on an instance finds it in the other state
                bit = ON if step.skill.startswith("turn") else OPEN
                want = step.skill in ("close", "turn off")
                for arr in (state.bits, self.init_bits):
                    arr[i] = arr[i] | bit if want else arr[i] & ~bit
            if step.skill == "open" and i >= 0:
                self.just_opened = i

    def _put_target_open(self, state: WorldState) -> None:
        """P5: a container the plan puts into without ever opening it (a box) starts open."""
        if state.cur_receptacle is None or state.held < 0:
            return
        r = select(state, facts.ithor_name(state.cur_receptacle), exclude=(state.held,))
        lay = self.layout
        if r >= 0 and r not in self.touched and lay.flags[r] & OPENABLE and not state.bits[r] & OPEN:
            self.touched.add(r)
            state.bits[r] |= OPEN
            self.init_bits[r] |= OPEN

    def _place(self, state: WorldState, i: int) -> None:
        del self.unplaced[i]
        lay = self.layout
        t = lay.types[i]
        avoid = self.guard.avoid(lay.types, state.loc, i) if self.guard else frozenset()
        # -1 means "no such receptacle" below; a floor code (<= FLOOR_BASE) is a placement.
        where = self._container_here(state, t) if self.found_any else -1  # P1
        if where in avoid:
            where = -1
        if where == -1:
            where = self._reachable_host(t, avoid)  # P2
        if where == -1:
            where = floor_at(state.agent if state.agent != lay.start else 0)
        state.loc[i] = where
        self.init_loc[i] = where
        if not self.found_any:  # P3: acted on before any find: the agent starts by it
            if where >= 0:
                home = lay.home[where] if lay.flags[where] & IS_STATIC else state.site(where)
            else:
                home = FLOOR_BASE - where
            state.agent = home
            self.agent0 = home

    def _container_here(self, state: WorldState, t: str) -> int:
        """P1: the container the previous step opened, if it is still open, here, and takes ``t``."""
        c, lay = self.prev_opened, self.layout
        if c >= 0 and state.bits[c] & OPEN and state.visible(c) and lay.flags[c] & RECEPTACLE:
            return c if facts.fits(t, lay.types[c]) else -1
        return -1

    def _reachable_host(self, t: str, avoid: frozenset[int]) -> int:
        """P2: a receptacle the agent reaches at once (not a closed container), a floor code, or -1."""
        h = self._draw_host(t, frozenset())
        if h >= 0 and h in avoid:  # G1: not in the goal's receptacle; redraw among the others
            h = self._draw_host(t, avoid)
        return h

    def _draw_host(self, t: str, avoid: frozenset[int]) -> int:
        lay = self.layout
        if t == "FloorLamp":
            hosts = [h for h in self.reachable if lay.types[h] in facts.FLOOR_LAMP_NEAR] or self.reachable
            return floor_at(lay.home[hosts[self.rng.randrange(len(hosts))]]) if hosts else -1
        if t == "DeskLamp":
            pool = [h for h in self.reachable if lay.types[h] in facts.DESK_LAMP_HOSTS] or self.reachable
        else:
            by_type: dict[str, list[int]] = {}
            for h in self.reachable:
                if facts.fits(t, lay.types[h]) and h not in avoid:
                    by_type.setdefault(lay.types[h], []).append(h)
            hinted = [t2 for t2 in self.hints.get(t, ()) if t2 in by_type]
            if hinted:  # the step descriptions say where it was ("the knife on the counter")
                by_type = {t2: by_type[t2] for t2 in hinted}
            if not by_type:
                # Only closed containers take it (a plunger: cabinets; carts are rare): it stands on the
                # floor, by what THOR stands it near, or by a receptacle that would take it.
                statics = [h for h in range(lay.n) if lay.flags[h] & IS_STATIC]
                near = floor_spot(self.rng, t, statics, lay.types)
                if near < 0:
                    fitting = [h for h in statics if facts.fits(t, lay.types[h]) and h not in avoid]
                    near = fitting[self.rng.randrange(len(fitting))] if fitting else -1
                return floor_at(lay.home[near]) if near >= 0 else -1
            pool = by_type[sorted(by_type)[self.rng.randrange(len(by_type))]]
        return pool[self.rng.randrange(len(pool))] if pool else -1


def fit_plan(
    layout: Layout,
    loc: list[int],
    bits: list[int],
    agent: int,
    lazy: list[int],
    plan: tuple[str, ...],
    rules: Rules,
    rng: random.Random,
    reachable: list[int],
    hints: dict[str, tuple[str, ...]] | None = None,
    guard: GoalGuard | None = None,
) -> tuple[list[int], list[int], int]:
    """Dry-run ``plan``; return the start ``loc``, ``bits`` and agent place it implies.

    ``hints`` maps object types to the receptacle types the step descriptions name for them (rule P2);
    ``guard`` keeps goal targets out of the goal's receptacles (G1).
    """
    fitter = _Fitter(layout, loc, bits, agent, lazy, rng, reachable, hints or {}, guard)
    state = WorldState(layout, list(loc), list(bits), rules)
    state.agent = agent
    for step in plan:
        execute(state, step, fitter)
    for i in list(fitter.unplaced):
        fitter.init_loc[i] = ABSENT  # never reached: the caller places it freely
    return fitter.init_loc, fitter.init_bits, fitter.agent0
