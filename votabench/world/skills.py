"""The 8 skills with the reference evaluator's behaviour (docs/semantics.md §2): parsing, instance choice,
reach, effects and the exact messages.

:func:`execute` runs one step text on a :class:`WorldState` and returns an :class:`Outcome`. It never
raises on bad text: an unsupported or empty step is a failed step (the reference raises an
``AssertionError`` there, which its loop swallows; ``Outcome.exception`` records that).

``Outcome.category`` classifies a failure for error analysis:
``ok`` | ``invalid`` (not a skill) | ``unknown_object`` (nothing of that name in the scene) |
``affordance`` (the object cannot do that: open a potato, put a pan in a mug) |
``dependency`` (a precondition is unmet: not at its place, inside a closed container, hand full/empty,
appliance open) | ``redundant`` (already open/closed/on/off) | ``exception`` (the reference would crash).
``Outcome.reason`` says why in words; ``Outcome.message`` is the reference's exact message.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

from votabench.answer import split_step
from votabench.vocab import SKILLS
from votabench.wording import a_an
from votabench.world import facts
from votabench.world.state import (
    ABSENT,
    HELD,
    INHERITED,
    IS_SLICE,
    ON,
    OPEN,
    OPENABLE,
    PICKUP,
    RECEPTACLE,
    SLICEABLE,
    TOGGLEABLE,
    WorldState,
    floor_at,
)


def _a(obj_type: str) -> str:
    """``an apple slice`` for ``AppleSliced``: reasons name objects as a person would."""
    return a_an(facts.natural_word(obj_type))


_INF = float("inf")


@dataclass(frozen=True, slots=True)
class ParsedStep:
    skill: str  # one of SKILLS, or "drop"
    name: str  # the iTHOR name (``CounterTop``); "" for drop
    word: str  # the raw object text after the verb and article


@dataclass(frozen=True, slots=True)
class Outcome:
    success: bool
    message: str
    skill: str | None = None
    target: str | None = None  # iTHOR name the step named
    category: str = "ok"
    reason: str = ""
    exception: bool = False
    dropped: bool = False  # put down dropped the held object (no receptacle found first, or the fallback)
    put_fallback: str | None = None  # the failed put's message when the fallback dropped the object


# The reference strips these with str.replace (every occurrence), in this order.
_STRIP: dict[str, tuple[str, ...]] = {
    "find": ("find a ", "find an ", "find "),
    **{v: (f"{v} the ", f"{v} ") for v in SKILLS[1:]},
}


def parse_step(text: str) -> ParsedStep | None:
    """The reference's dispatch (prefix order, article stripping, capwords mapping); None if unsupported."""
    if not isinstance(text, str):
        return None
    return _parse(text)


@lru_cache(maxsize=8192)
def _parse(text: str) -> ParsedStep | None:
    hit = split_step(text)
    if hit is not None:
        skill = hit[0]
        word = text  # the reference strips the verb and articles from the whole text, not from the rest
        for s in _STRIP[skill]:
            word = word.replace(s, "")
        return ParsedStep(skill, facts.ithor_name(word), word)
    if text.startswith("drop"):
        return ParsedStep("drop", "", "")
    return None


class Hook(Protocol):
    """Called before a parsed step acts (the layout's plan dry run places objects lazily through it)."""

    def before(self, state: WorldState, step: ParsedStep) -> None: ...


def execute(state: WorldState, text: str, hook: Hook | None = None) -> Outcome:
    """Run one step text. Updates the state in place; never raises on any text."""
    # cur_receptacle is reset on every call but open/put down, even for invalid steps (D.0).
    if not (isinstance(text, str) and text.startswith(("put down ", "open "))):
        state.cur_receptacle = None
    step = _parse(text) if isinstance(text, str) else None
    if step is None:
        shown = text if isinstance(text, str) else repr(text)
        return Outcome(
            False,
            f"Unsupported step {shown!r}: expected a skill ({', '.join(SKILLS)}) followed by an object",
            None,
            None,
            "invalid",
            "not a skill the evaluator can dispatch",
            exception=True,
        )
    if step.skill == "slice":
        state.sliced_pref = True  # set before anything else, whatever happens next
    if hook is not None:
        hook.before(state, step)
    fn = _DISPATCH[step.skill]
    return fn(state, step)


# ---------------------------------------------------------------------------------------------- lookup
def select(
    state: WorldState,
    name: str,
    *,
    pickupable: bool = False,
    toggleable: bool = False,
    visibility: bool = False,
    sliced: bool = False,
    exclude: frozenset[int] | tuple[int, ...] = (),
    inherited: bool = False,
) -> int:
    """``get_obj_id_from_name``: argmin of distance + penalties over objects whose id prefix is ``name``."""
    lay = state.layout
    cands = lay.by_name.get(name.casefold())
    if not cands:
        return -1
    loc, flags, jitter = state.loc, lay.flags, lay.jitter
    agent = state.agent
    drow = lay.dist[agent]
    best, best_score = -1, _INF
    for i in cands:
        if loc[i] == ABSENT or i in exclude:
            continue
        f = flags[i]
        if (
            (pickupable and not f & PICKUP)
            or (toggleable and not f & TOGGLEABLE)
            or (inherited and not f & INHERITED)
        ):
            continue
        s = state.site(i)
        score = drow[s] + jitter[i] if s >= 0 else 50.0
        if s != agent:
            score += 0.01  # same-pose places: the one the agent stands at is nearest
        closed = state.enclosed(i)
        if closed:
            score += 100000.0
        if lay.types[i] == "StoveBurner" and i in loc:
            score += 10000.0
        if visibility and (closed or s != agent):
            score += 1000.0
        if sliced and f & IS_SLICE:
            score -= 100.0
        if score < best_score:
            best, best_score = i, score
    return best


def _not_here(state: WorldState, i: int) -> str:
    cp = state.closed_parent(i)
    if cp >= 0:
        return f"it is inside the closed {facts.natural_word(state.layout.types[cp])}"
    return "it is not at the agent's place (find it first)"


# ---------------------------------------------------------------------------------------------- skills
def _find(state: WorldState, step: ParsedStep) -> Outcome:
    state.cur_receptacle = step.word  # the raw word, even if the find fails
    i = select(state, step.name, visibility=True, sliced=state.sliced_pref)
    if i < 0:
        return Outcome(
            False,
            f"Cannot find {step.name}",
            "find",
            step.name,
            "unknown_object",
            f"no {step.name} in this scene",
        )
    s = state.site(i)
    if s >= 0:
        state.agent = s
    state.place = i
    return Outcome(True, "", "find", step.name)


def _pick(state: WorldState, step: ParsedStep) -> Outcome:
    T = step.name
    i = select(state, T, pickupable=True, visibility=True, sliced=state.sliced_pref)
    if i < 0:
        some = select(state, T)
        if some >= 0:
            return Outcome(
                False, f"Cannot find {T} to pick up", "pick up", T, "affordance", f"{T} cannot be picked up"
            )
        return Outcome(
            False, f"Cannot find {T} to pick up", "pick up", T, "unknown_object", f"no {T} in this scene"
        )
    lay = state.layout
    visible = state.visible(i)
    parent = state.loc[i]
    if not visible and parent >= 0:
        r = lay.ids[parent].split("|", 1)[0]
        return Outcome(
            False, f"{T} is not visible because it is in {r}", "pick up", T, "dependency", _not_here(state, i)
        )
    if state.held >= 0:
        return Outcome(
            False,
            f"Robot is currently holding {lay.types[state.held]}",
            "pick up",
            T,
            "dependency",
            "the hand is full",
        )
    if not visible:
        return Outcome(
            False, "Robot is not holding any object", "pick up", T, "dependency", _not_here(state, i)
        )
    state.loc[i] = HELD
    state.held = i
    return Outcome(True, "", "pick up", T)


def _drop(state: WorldState) -> str:
    if state.held < 0:
        return "Robot is not holding any object"
    state.loc[state.held] = floor_at(state.agent)
    state.held = -1
    return ""


def _drop_skill(state: WorldState, step: ParsedStep) -> Outcome:
    msg = _drop(state)
    if msg:
        return Outcome(False, msg, "drop", None, "dependency", "the hand is empty")
    return Outcome(True, "", "drop", None)


def _put_attempt(state: WorldState, r: int) -> str:
    """Why a PutObject of the held object into ``r`` fails, or "" if it succeeds."""
    lay = state.layout
    f = lay.flags[r]
    held = state.held
    if not f & RECEPTACLE:
        return "affordance:it is not a receptacle"
    if r == held or held in state.ancestors(r):
        return "affordance:it is the held object or inside it"
    if not state.visible(r):
        return "dependency:" + _not_here(state, r)
    if f & OPENABLE and not state.bits[r] & OPEN:
        return f"dependency:the {facts.natural_word(lay.types[r])} is closed"
    if state.rules.put_requires_fit and not facts.fits(lay.types[held], lay.types[r]):
        return f"affordance:{_a(lay.types[held])} does not fit in {_a(lay.types[r])}"
    return ""


def _put(state: WorldState, step: ParsedStep) -> Outcome:
    if state.cur_receptacle is None:
        msg = _drop(state)
        if msg:
            return Outcome(False, msg, "put down", None, "dependency", "the hand is empty")
        return Outcome(True, "", "put down", None, dropped=True)
    R = facts.ithor_name(state.cur_receptacle)
    if state.held < 0:
        return Outcome(
            False, "Robot is not holding any object", "put down", R, "dependency", "the hand is empty"
        )
    held = state.held
    exclude = frozenset((held, *state.contents(held, nested=True)))
    first_fail = ""
    message = ""
    # The reference tries the nearest instance, then the next nearest; first any instance of R, then only
    # inherited (basin) ones. The last attempt's message is what counts (D.3).
    for inherited in (False, True):
        first = -1
        for k in (0, 1):
            r = select(state, R, exclude=exclude | {first} if k == 1 else exclude, inherited=inherited)
            if r < 0:
                message = f"Cannot find {R}"
                continue
            if k == 0:
                first = r
            fail = _put_attempt(state, r)
            if not fail:
                state.loc[held] = r
                state.held = -1
                return Outcome(True, "", "put down", R)
            message = f"Putting the object on {R} failed"
            first_fail = first_fail or fail
    category, _, reason = (first_fail or f"unknown_object:no {R} in this scene").partition(":")
    if state.rules.drop_fallback and len(message) > 16:
        _drop(state)  # holding, so the drop succeeds with "" and the step reports success
        return Outcome(
            True,
            "",
            "put down",
            R,
            "ok",
            f"put failed ({reason}); the object was dropped here",
            dropped=True,
            put_fallback=message,
        )
    return Outcome(False, message, "put down", R, category, reason)


def _open_close(state: WorldState, step: ParsedStep, opening: bool) -> Outcome:
    T = step.name
    verb = "open" if opening else "close"
    i = select(state, T)
    if i < 0:
        return Outcome(
            False, f"Cannot find {T} to {verb}", verb, T, "unknown_object", f"no {T} in this scene"
        )
    fail = "Open action failed" if opening else "Close action failed"
    lay = state.layout
    if not lay.flags[i] & OPENABLE:
        return Outcome(
            False,
            fail,
            verb,
            T,
            "affordance",
            f"{_a(lay.types[i])} cannot be {'opened' if opening else 'closed'}",
        )
    if not state.visible(i):
        return Outcome(False, fail, verb, T, "dependency", _not_here(state, i))
    is_open = bool(state.bits[i] & OPEN)
    if is_open == opening:
        return Outcome(
            False,
            fail,
            verb,
            T,
            "redundant",
            f"the {facts.natural_word(lay.types[i])} is already {'open' if is_open else 'closed'}",
        )
    if opening:
        state.bits[i] |= OPEN
    else:
        state.bits[i] &= ~OPEN
        if lay.types[i] == "Fridge":
            fridge = lay.first_of_type("Fridge")
            state.cooled |= _mask(state.contents(fridge, state.rules.nested_containment))
    return Outcome(True, "", verb, T)


def _open(state: WorldState, step: ParsedStep) -> Outcome:
    return _open_close(state, step, True)


def _close(state: WorldState, step: ParsedStep) -> Outcome:
    return _open_close(state, step, False)


def _mask(objs: list[int]) -> int:
    m = 0
    for i in objs:
        m |= 1 << i
    return m


def _toggle(state: WorldState, step: ParsedStep, on: bool) -> Outcome:
    T = step.name
    verb = "turn on" if on else "turn off"
    i = select(state, T, toggleable=True)
    if i < 0:
        some = select(state, T)
        cat = "affordance" if some >= 0 else "unknown_object"
        return Outcome(
            False,
            f"Cannot find {T} to {verb}",
            verb,
            T,
            cat,
            f"{T} cannot be turned on or off" if some >= 0 else f"no {T} in this scene",
        )
    fail = "Turn on action failed" if on else "Turn off action failed"
    lay = state.layout
    if not state.visible(i):
        return Outcome(False, fail, verb, T, "dependency", _not_here(state, i))
    if bool(state.bits[i] & ON) == on:
        return Outcome(
            False,
            fail,
            verb,
            T,
            "redundant",
            f"the {facts.natural_word(lay.types[i])} is already {'on' if on else 'off'}",
        )
    t = lay.types[i]
    if on and t == "Microwave" and state.rules.microwave_requires_closed and state.bits[i] & OPEN:
        return Outcome(False, fail, verb, T, "dependency", "the microwave is open")
    if not on:
        state.bits[i] &= ~ON
        return Outcome(True, "", verb, T)
    state.bits[i] |= ON
    nested = state.rules.nested_containment
    if t == "Microwave":
        state.heated |= _mask(state.contents(lay.first_of_type("Microwave"), nested))
    elif t == "Faucet":
        basin = _closest_visible_basin(state, i)
        if basin < 0:
            # ALFRED raises "No closest SinkBasin found!" here; the faucet stays on, nothing is cleaned.
            return Outcome(
                False,
                "No closest SinkBasin found!",
                verb,
                T,
                "exception",
                "no sink basin is visible from here",
                exception=True,
            )
        state.cleaned |= _mask(state.contents(basin, nested))
    return Outcome(True, "", verb, T)


def _closest_visible_basin(state: WorldState, faucet: int) -> int:
    lay = state.layout
    fs = state.site(faucet)
    best, best_d = -1, _INF
    for b in lay.by_name.get("sink", ()):
        if lay.types[b] != "SinkBasin" or not state.visible(b):
            continue
        d = lay.dist[fs][state.site(b)] + lay.jitter[b]
        if d < best_d:
            best, best_d = b, d
    return best


def _turn_on(state: WorldState, step: ParsedStep) -> Outcome:
    return _toggle(state, step, True)


def _turn_off(state: WorldState, step: ParsedStep) -> Outcome:
    return _toggle(state, step, False)


def _slice(state: WorldState, step: ParsedStep) -> Outcome:
    T = step.name
    i = select(state, T)
    if i < 0:
        return Outcome(
            False, f"Cannot find {T} to slice", "slice", T, "unknown_object", f"no {T} in this scene"
        )
    lay = state.layout
    fail = "Slice action failed"
    if not lay.flags[i] & SLICEABLE:
        return Outcome(False, fail, "slice", T, "affordance", f"{_a(lay.types[i])} cannot be sliced")
    if not state.visible(i):
        return Outcome(False, fail, "slice", T, "dependency", _not_here(state, i))
    if state.loc[i] == HELD:
        return Outcome(False, fail, "slice", T, "dependency", "it is held (put it down first)")
    if state.rules.slice_requires_knife and (state.held < 0 or lay.types[state.held] not in facts.KNIVES):
        return Outcome(False, fail, "slice", T, "dependency", "slicing needs a knife in hand")
    where = state.loc[i]
    for j in lay.slices.get(i, ()):
        state.loc[j] = where
    state.loc[i] = ABSENT
    if state.place == i:
        state.place = -1
    return Outcome(True, "", "slice", T)


_DISPATCH = {
    "find": _find,
    "pick up": _pick,
    "put down": _put,
    "open": _open,
    "close": _close,
    "turn on": _turn_on,
    "turn off": _turn_off,
    "slice": _slice,
    "drop": _drop_skill,
}

__all__ = [
    "SKILLS",
    "Hook",
    "Outcome",
    "ParsedStep",
    "execute",
    "parse_step",
    "select",
]
