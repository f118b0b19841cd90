"""The project's expert: a (near-)shortest skill plan from a true world state to the episode's goal.

``solve(state, episode)`` composes the task type's stages (acquire the target, slicing it if needed;
heat / cool / clean it; place it, or stack it in the movable receptacle, or take it to the lamp) from
the *current* state, simulating every step on a copy so each choice of instance is the one the skills
will really make. It picks up where the state stands, so replanning mid-episode is consistent (after
one step of its own plan the new plan is the rest of the old one, or as long):

* an object at the agent's place but shut in (the ``find`` ended at a closed drawer) is reached by
  opening what encloses it, without a second ``find``; a held object or an open door needs nothing;
* a put needs no ``find`` when the last ``find`` already aims it at the right receptacle here;
* heat / cool / clean resume from the sticky sets: an object already heated (cooled, cleaned) is just
  placed, one already inside the microwave (fridge, sink basin) is treated where it is;
* an object already in a movable receptacle is carried with it; a movable receptacle already in the
  goal receptacle is filled where it stands;
* a candidate plan stops at the first step after which the goal holds.

Where a stage has several ways to go on (use the object already treated or treat another; object or
receptacle first), every combination is simulated and the shortest plan that reaches the goal wins;
longer candidates are cut as soon as they exceed the best one. The expert never closes doors or turns
appliances off unless the goal needs it, which is why its plans are usually shorter than the upstream
ones. It raises :class:`ExpertError` when no candidate reaches the goal.

Slicing uses a knife by default (``use_knife=True``) even though the reference rules do not ask for
one, so that the plans stay natural as worked examples and training data.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from votabench.errors import VotabenchError
from votabench.world import facts
from votabench.world.goals import Goal, goal_for, inside, matching
from votabench.world.skills import execute, select
from votabench.world.state import ON, OPEN, OPENABLE, PICKUP, RECEPTACLE, TOGGLEABLE, Layout, WorldState

if TYPE_CHECKING:
    from votabench.data.models import Episode

MAX_PLAN = 60
MAX_CANDIDATES = 64  # simulated candidate plans per solve() (a handful in practice)

# heat / cool / clean: the sticky set, the appliance type and the word that reaches it
_TREATMENT = {
    "pick_heat_then_place_in_recep": ("heated", "Microwave", "microwave"),
    "pick_cool_then_place_in_recep": ("cooled", "Fridge", "fridge"),
    "pick_clean_then_place_in_recep": ("cleaned", "SinkBasin", "sink"),
}


class ExpertError(VotabenchError):
    """The expert found no plan that reaches the goal from this state."""


class _Fail(Exception):
    """A stage could not be completed in this candidate plan."""


class _Reached(Exception):
    """The goal holds: the candidate plan ends here."""


_goal_cache: dict[tuple[str, int], tuple[object, Goal]] = {}


def _goal(state: WorldState, episode: Episode) -> Goal:
    key = (episode.id, id(state.layout))
    hit = _goal_cache.get(key)
    if hit is not None and hit[0] is state.layout:
        return hit[1]
    g = goal_for(episode, state.layout)
    if len(_goal_cache) > 4096:
        _goal_cache.clear()
    _goal_cache[key] = (state.layout, g)
    return g


_match_cache: dict[tuple[int, str, int], tuple[object, frozenset[int]]] = {}


def _matching(layout: Layout, name: str, flag: int) -> frozenset[int]:
    """:func:`~votabench.world.goals.matching` as a set, cached per layout (planning asks often)."""
    key = (id(layout), name, flag)
    hit = _match_cache.get(key)
    if hit is not None and hit[0] is layout:
        return hit[1]
    objs = frozenset(matching(layout, name, flag))
    if len(_match_cache) > 16384:
        _match_cache.clear()
    _match_cache[key] = (layout, objs)
    return objs


class _Plan:
    """A candidate plan being simulated on its own copy of the world.

    ``choose(n)`` is a branch point: the candidate takes the option its ``choices`` prescribe (0 past
    their end) and records ``(option, n)`` in ``taken``, from which :func:`solve` enumerates the rest.
    """

    def __init__(self, state: WorldState, goal: Goal, choices: tuple[int, ...], bound: int) -> None:
        self.sim = state.copy()
        self.goal = goal
        self.steps: list[str] = []
        self.bound = bound
        self.choices = choices
        self.taken: list[tuple[int, int]] = []

    def choose(self, n: int) -> int:
        if n <= 1:
            return 0
        k = len(self.taken)
        c = self.choices[k] if k < len(self.choices) else 0
        self.taken.append((c, n))
        return c

    def do(self, step: str, must: bool = True) -> bool:
        if len(self.steps) >= self.bound:
            raise _Fail("plan too long")
        out = execute(self.sim, step)
        self.steps.append(step)
        if must and not out.success:
            raise _Fail(f"{step!r}: {out.message}")
        if self.goal.verify(self.sim):
            raise _Reached
        return out.success

    # -------------------------------------------------------------- reach
    def shut(self, i: int) -> list[int]:
        """The closed openable containers around ``i``, outermost first (the order they open in)."""
        s = self.sim
        flags = s.layout.flags
        return [c for c in reversed(s.ancestors(i)) if flags[c] & OPENABLE and not s.bits[c] & OPEN]

    def opens_here(self, c: int) -> bool:
        """Whether ``open`` of ``c``'s word here would act on ``c``."""
        s = self.sim
        return select(s, facts.ithor_name(facts.step_word(s.layout.types[c]))) == c

    def open_at(self, c: int) -> None:
        if not self.opens_here(c):
            raise _Fail("open would act on another instance")
        self.do(f"open {facts.step_word(self.sim.layout.types[c])}")

    def open_chain(self, i: int) -> None:
        for _ in range(3):
            chain = self.shut(i)
            if not chain:
                return
            self.open_at(chain[0])

    def reach(self, word: str, wanted: frozenset[int]) -> int:
        """Make one object of ``wanted`` visible (find it, open what encloses it); return it."""
        s = self.sim
        here = [i for i in wanted if s.visible(i)]
        if here:
            return min(here)
        # Already standing at it (a find that ended at a closed drawer): open, don't find again.
        shut_here = [i for i in wanted if s.exists(i) and s.site(i) == s.agent]
        for i in sorted(shut_here, key=lambda i: (len(self.shut(i)), i)):
            chain = self.shut(i)
            if chain and self.opens_here(chain[0]):
                self.open_chain(i)
                if s.visible(i):
                    return i
                raise _Fail(f"{word} is still out of reach")
        if self._finds(word) not in wanted:
            # find would go to another one (an untreated slice nearer than the heated one): go where a
            # wanted one is by finding what it is in, or in two finds, via some other object.
            ranked = [i for i in sorted(wanted, key=self._cost) if s.exists(i) and s.site(i) >= 0]
            for hops in (1, 2):
                for i in ranked:
                    inner = [facts.step_word(s.layout.types[c]) for c in s.ancestors(i)[::-1]]
                    route = self.route(s.site(i), inner, hops)
                    if route:
                        for w in route:
                            self.do(f"find {w}")
                        self.open_chain(i)
                        if not s.visible(i):
                            raise _Fail(f"{word} is still out of reach")
                        return i
        self.do(f"find {word}")
        i = s.place
        if i not in wanted:
            raise _Fail(f"find {word} went to another object")
        self.open_chain(i)
        if not s.visible(i):
            raise _Fail(f"{word} is still out of reach")
        return i

    def route(self, site: int, words: list[str], hops: int = 2) -> list[str] | None:
        """The finds (at most ``hops``) that take the agent to ``site``: ``words`` or the name of
        something standing there; via any object of the scene where no single find gets there."""
        s = self.sim
        types = s.layout.types
        there = list(
            dict.fromkeys(
                [*words, *(facts.step_word(types[i]) for i in range(len(types)) if s.site(i) == site)]
            )
        )

        def lands(w: str) -> bool:
            j = self._finds(w)
            return j >= 0 and s.site(j) == site

        for w in there:
            if lands(w):
                return [w]
        if hops < 2:
            return None
        agent = s.agent
        try:
            for w1 in dict.fromkeys(facts.step_word(t) for i, t in enumerate(types) if s.exists(i)):
                j = self._finds(w1)
                a = s.site(j) if j >= 0 else -1
                if a < 0 or a in (agent, site):
                    continue
                s.agent = a  # as if found: select() measures from the agent's place
                for w2 in there:
                    if lands(w2):
                        return [w1, w2]
                s.agent = agent
        finally:
            s.agent = agent
        return None

    # -------------------------------------------------------------- hands
    def free_hand(self) -> None:
        s = self.sim
        if s.held < 0:
            return
        w = facts.step_word(s.layout.types[s.held])
        if s.cur_receptacle is not None:
            # A put aims at the last find target; where that fails and keeps the object (a short name
            # like "Sofa"), a (failing) pick up clears the target so that the put becomes a drop.
            snap = s.snapshot()
            execute(s, f"put down {w}")
            kept = s.held >= 0
            s.restore(snap)
            if kept:
                self.do(f"pick up {w}", must=False)
        self.do(f"put down {w}")
        if s.held >= 0:
            raise _Fail("could not free the hand")

    def acquire(self, wanted: frozenset[int]) -> int:
        """Hold one object of ``wanted``."""
        s = self.sim
        if s.held in wanted:
            return s.held
        live = frozenset(i for i in wanted if s.exists(i))
        if not live:
            raise _Fail("nothing to acquire")
        self.free_hand()
        types = s.layout.types
        word = facts.step_word(types[self._cheapest(live)])
        self.reach(word, frozenset(i for i in live if facts.step_word(types[i]) == word))
        self.do(f"pick up {word}")
        if s.held not in wanted:
            raise _Fail(f"pick up {word} took another object")
        return s.held

    def _cost(self, i: int) -> tuple[int, float, int]:
        """Steps to reach ``i`` (a find unless here, and the opens), then distance: the cheaper first."""
        s = self.sim
        site = s.site(i)
        steps = (0 if site == s.agent else 1) + len(self.shut(i))
        return steps, s.layout.dist[s.agent][site] if site >= 0 else 1e9, i

    def _cheapest(self, objs: frozenset[int]) -> int:
        """The object that needs the fewest steps to reach (``Knife`` goals also take butter knives)."""
        return min(objs, key=self._cost)

    def _finds(self, word: str) -> int:
        """The object ``find {word}`` would go to."""
        s = self.sim
        return select(s, facts.ithor_name(word), visibility=True, sliced=s.sliced_pref)

    def make_slices(self, whole_type: str, use_knife: bool) -> None:
        s = self.sim
        lay = s.layout
        wholes = frozenset(i for i, t in enumerate(lay.types) if t == whole_type and s.exists(i))
        if not wholes:
            raise _Fail(f"no {whole_type} to slice")
        if use_knife or s.rules.slice_requires_knife:
            knives = frozenset(i for i, t in enumerate(lay.types) if t in facts.KNIVES and s.exists(i))
            if not knives:
                raise _Fail("no knife")
            if s.held not in knives:
                # knife or butter knife: the nearer one is not always the one that makes the plan shorter
                words = sorted(
                    {facts.step_word(lay.types[k]) for k in knives},
                    key=lambda w: min(self._cost(k) for k in knives if facts.step_word(lay.types[k]) == w),
                )
                w = words[self.choose(len(words))]
                # kept in hand: the next pick up drops it (slicing cleared the put target)
                self.acquire(frozenset(k for k in knives if facts.step_word(lay.types[k]) == w))
        elif s.held >= 0:
            self.free_hand()
        word = facts.step_word(whole_type)
        self.reach(word, wholes)
        self.do(f"slice {word}")

    # -------------------------------------------------------------- put
    def place_in(self, parent_word: str, recs: frozenset[int]) -> int:
        """Put the held object into one of ``recs``; return it."""
        s = self.sim
        h = s.held
        if h < 0:
            raise _Fail("nothing held to place")
        R = facts.ithor_name(parent_word)
        aimed = s.cur_receptacle is not None and facts.ithor_name(s.cur_receptacle).casefold() == R.casefold()
        target = self._put_target(R, h) if aimed else -1
        if not aimed or not (self._lands(h) in recs or (target in recs and s.site(target) == s.agent)):
            self.do(f"find {parent_word}")
            target = self._put_target(R, h)
        lands = self._lands(h)
        flags = s.layout.flags
        shut = target in recs and (
            bool(self.shut(target)) or (flags[target] & OPENABLE and not s.bits[target] & OPEN)
        )
        # The put falls through a closed nearest instance to the next one; opening the nearest one
        # instead can matter (two boxes on a sofa: the one a later pick up takes is the nearest).
        if lands not in recs or (shut and target != lands and self.choose(2) == 1):
            if target not in recs:
                raise _Fail(f"no {R} to put into here")
            self.open_chain(target)
            if flags[target] & OPENABLE and not s.bits[target] & OPEN:
                self.open_at(target)
        self.do(f"put down {facts.step_word(s.layout.types[h])}")
        if s.loc[h] not in recs:
            raise _Fail(f"the put into {R} did not land")
        return s.loc[h]

    def _lands(self, h: int) -> int:
        """Where a put down of the held ``h`` would land now (the receptacle, or < 0: kept / dropped)."""
        s = self.sim
        snap = s.snapshot()
        execute(s, f"put down {facts.step_word(s.layout.types[h])}")
        where = s.loc[h]
        s.restore(snap)
        return where

    def _put_target(self, R: str, h: int) -> int:
        """The instance a put would land in: the first of the nearest two that is a receptacle."""
        s = self.sim
        ex = frozenset((h, *s.contents(h, nested=True)))
        for inherited in (False, True):
            r = select(s, R, exclude=ex, inherited=inherited)
            if r >= 0 and s.layout.flags[r] & RECEPTACLE:
                return r
            if r >= 0:
                r2 = select(s, R, exclude=ex | {r}, inherited=inherited)
                if r2 >= 0 and s.layout.flags[r2] & RECEPTACLE:
                    return r2
        return -1

    # -------------------------------------------------------------- heat / cool / clean
    def in_appliance(self, app_type: str, i: int) -> int:
        """The appliance whose activation would treat ``i`` where it is, or -1."""
        s = self.sim
        lay = s.layout
        if app_type == "SinkBasin":
            where = s.loc[i]
            while where >= 0:
                if lay.types[where] == "SinkBasin":
                    return where
                where = s.loc[where] if s.rules.nested_containment else -1
            return -1
        # The reference treats the contents of the scene's *first* microwave / fridge.
        first = lay.first_of_type(app_type)
        return first if first >= 0 and inside(s, i, frozenset((first,))) else -1

    def activate(self, kind: str, app: int, word: str, via: int = -1) -> None:
        """Close the fridge / run the microwave / run the faucet over ``app`` (which holds the object);
        the agent gets there by finding the appliance or, where that goes elsewhere (two sinks), the
        object ``via`` inside it, or anything that stands there."""
        s = self.sim
        if not s.visible(app):
            words = [word] if via < 0 else [word, facts.step_word(s.layout.types[via])]
            route = self.route(s.site(app), words)
            if route is None:
                raise _Fail(f"no find leads to that {word}")
            for w in route:
                self.do(f"find {w}")
            if not s.visible(app):
                raise _Fail(f"the {word} is out of reach")
        if kind == "heated":
            if select(s, "Microwave", toggleable=True) != app:
                raise _Fail("the microwave switch would act elsewhere")
            if s.bits[app] & ON:
                self.do("turn off microwave")
            if s.rules.microwave_requires_closed and s.bits[app] & OPEN:
                self.do("close microwave")
            self.do("turn on microwave")
        elif kind == "cooled":
            if select(s, "Fridge") != app:
                raise _Fail("close fridge would act elsewhere")
            if not s.bits[app] & OPEN:
                self.do("open fridge")
            self.do("close fridge")
        else:
            faucet = select(s, "Faucet", toggleable=True)
            if faucet < 0 or not s.visible(faucet):
                raise _Fail("no faucet at this sink")
            if s.bits[faucet] & ON:
                self.do("turn off faucet")
            self.do("turn on faucet")


def _targets(state: WorldState, episode: Episode) -> frozenset[int]:
    return _matching(state.layout, episode.goal.object_target, PICKUP)


def _exact(state: WorldState, objs: frozenset[int], obj_type: str) -> frozenset[int]:
    """The existing objects of exactly ``obj_type`` (a ``Pot`` goal also matches potatoes); all if none."""
    exact = frozenset(i for i in objs if state.layout.types[i] == obj_type and state.exists(i))
    return exact or objs


def _strategies(episode: Episode, use_knife: bool, any_type: bool = False) -> list[Callable[[_Plan], object]]:
    """Candidate plans for the task type; ``any_type`` lets substring matches stand in (a butter knife
    for a ``Knife`` goal) instead of preferring the goal's exact type."""
    g = episode.goal
    tt = episode.task_type
    parent_word = facts.step_word(g.parent) if g.parent else ""

    def get_target(p: _Plan) -> int:
        s = p.sim
        P = _targets(s, episode)
        if g.sliced and not any(s.exists(i) for i in P):
            p.make_slices(g.object, use_knife)
        return p.acquire(P if any_type else _exact(s, P, g.object_target))

    def recs(p: _Plan) -> frozenset[int]:
        return _matching(p.sim.layout, g.parent or "", RECEPTACLE)

    if tt == "pick_and_place_simple":
        return [lambda p: (get_target(p), p.place_in(parent_word, recs(p)))]
    if tt in _TREATMENT:
        kind, app_type, app_word = _TREATMENT[tt]

        def treat_place(p: _Plan) -> None:
            s = p.sim
            P = _targets(s, episode)
            if g.sliced and not any(s.exists(i) for i in P):
                p.make_slices(g.object, use_knife)
            live = [i for i in P if s.exists(i)]
            marks = getattr(s, kind)
            loaded = {a: i for i in live if not marks >> i & 1 and (a := p.in_appliance(app_type, i)) >= 0}
            ways = (["treated"] if any(marks >> i & 1 for i in live) else []) + (["loaded"] if loaded else [])
            way = [*ways, "fresh"][p.choose(len(ways) + 1)]
            if way == "loaded":  # treat it where it is
                app = sorted(loaded)[p.choose(len(loaded))]
                p.activate(kind, app, app_word, via=loaded[app])
            elif way == "fresh":
                h = get_target(p)
                if not getattr(s, kind) >> h & 1:
                    if app_type == "SinkBasin":
                        apps = frozenset(i for i, t in enumerate(s.layout.types) if t == app_type)
                    else:
                        apps = frozenset((s.layout.first_of_type(app_type),))
                    p.activate(kind, p.place_in(app_word, apps), app_word)
            marks = getattr(s, kind)
            treated = frozenset(i for i in P if s.exists(i) and marks >> i & 1)
            if not treated:
                raise _Fail(f"nothing {kind}")
            p.acquire(treated)
            p.place_in(parent_word, recs(p))

        return [treat_place]
    if tt == "look_at_obj_in_light":

        def look(p: _Plan) -> None:
            get_target(p)
            s = p.sim
            lamps = _matching(s.layout, g.toggle or "Lamp", TOGGLEABLE)
            lamp_word = facts.step_word(g.toggle or "FloorLamp")
            here = [i for i in lamps if s.visible(i)]
            if not here:
                p.do(f"find {lamp_word}")
                here = [i for i in lamps if s.visible(i)]
            if not any(s.bits[i] & ON for i in here):
                p.do(f"turn on {lamp_word}")

        return [look]
    if tt == "pick_and_place_with_movable_recep":
        mword = facts.step_word(g.mrecep or "")

        def stack(p: _Plan) -> None:
            s = p.sim
            P = _targets(s, episode)
            M_all = frozenset(i for i in _matching(s.layout, g.mrecep or "", PICKUP) if s.exists(i))
            M = M_all if any_type else _exact(s, M_all, g.mrecep or "")
            R = recs(p)
            loaded = sorted(m for m in M_all if any(inside(s, i, frozenset((m,))) for i in P))
            placed = sorted(m for m in M_all if m != s.held and inside(s, m, R))
            ways = (["loaded"] if loaded else []) + (["placed"] if placed else [])
            way = [*ways, "object first", "receptacle first"][p.choose(len(ways) + 2)]
            if way == "placed":  # fill the receptacle where it stands
                m = placed[p.choose(len(placed))]
                get_target(p)
                p.place_in(mword, frozenset((m,)))
                return
            if way == "receptacle first":
                m = p.acquire(M)
                p.place_in(parent_word, R)
                get_target(p)
                p.place_in(mword, frozenset((m,)))
                return
            if way == "loaded":  # carry it with what it holds
                m = loaded[p.choose(len(loaded))]
            else:
                get_target(p)
                m = p.place_in(mword, M)
            p.acquire(frozenset((m,)))
            p.place_in(parent_word, R)

        return [stack]
    raise ExpertError(f"unknown task type {tt!r}")


def solve(state: WorldState, episode: Episode, *, use_knife: bool = True) -> list[str]:
    """A shortest-found skill plan (without ``done``) from ``state`` to ``episode``'s goal."""
    goal = _goal(state, episode)
    if goal.verify(state):
        return []
    best: list[str] | None = None
    errors: list[str] = []
    kinds = {state.layout.types[i] for i in _targets(state, episode)}
    variants = [False] if kinds <= {episode.goal.object_target} and not episode.goal.mrecep else [False, True]
    budget = MAX_CANDIDATES
    for strategy in (s for any_type in variants for s in _strategies(episode, use_knife, any_type)):
        pending: list[tuple[int, ...]] = [()]
        while pending and budget > 0:
            budget -= 1
            choices = pending.pop()
            p = _Plan(state, goal, choices, MAX_PLAN if best is None else len(best) - 1)
            try:
                strategy(p)
                errors.append("plan ended without the goal: " + "; ".join(goal.failed(p.sim)))
            except _Reached:
                if best is None or len(p.steps) < len(best):
                    best = p.steps
            except _Fail as e:
                errors.append(str(e))
            # the options this candidate did not take, at each branch point past its prescribed ones
            for j in range(len(choices), len(p.taken)):
                prefix = tuple(c for c, _ in p.taken[:j])
                pending.extend((*prefix, k) for k in range(p.taken[j][1] - 1, 0, -1))
    if best is None:
        raise ExpertError(f"{episode.id}: no plan reaches the goal ({' | '.join(errors)})")
    return best


__all__ = ["ExpertError", "solve"]
