"""``describe(state)``: a deterministic English description of what the agent sees and holds.

It is the state text the world-model objective learns, so it is stable (object index order, fixed
phrasing) and faithful (only what is visible at the agent's place: closed containers hide their
contents). Example::

    You are at the fridge. The fridge is open, with an apple, a lettuce, 3 potato slices and a
    wine bottle inside. The butter knife is held.

:func:`~votabench.world.state.scene_view` gives the same content as data (for the renderer and for
analysis); what is visible is decided there, by :meth:`~votabench.world.state.WorldState.visible` alone.
"""

from __future__ import annotations

from votabench.world.state import (
    IS_STATIC,
    ON,
    OPEN,
    OPENABLE,
    RECEPTACLE,
    TOGGLEABLE,
    WorldState,
    scene_view,
)

_IRREGULAR = {"knife": "knives", "butter knife": "butter knives", "shelf": "shelves", "CD": "CDs"}


def _plural(word: str) -> str:
    if word in _IRREGULAR:
        return _IRREGULAR[word]
    if word.endswith(("s", "x", "ch", "sh")):
        return word + "es"
    return word + "s"


def _a(word: str) -> str:
    return ("an " if word[:1].lower() in "aeiou" else "a ") + word


def _marked(state: WorldState, i: int) -> str:
    bit = 1 << i
    if not (state.heated | state.cooled | state.cleaned) & bit:
        return state.layout.labels[i]
    adj = [
        m
        for m, s in (("heated", state.heated), ("cooled", state.cooled), ("clean", state.cleaned))
        if s & bit
    ]
    label = state.layout.labels[i]
    return " ".join((*adj, label)) if adj else label


def _list(state: WorldState, objs: list[int] | tuple[int, ...]) -> str:
    """``an apple, 2 knives and a plate`` (same names grouped, in first-appearance order)."""
    if len(objs) == 1:
        return _a(_marked(state, objs[0]))
    counts: dict[str, int] = {}
    for i in objs:
        w = _marked(state, i)
        counts[w] = counts.get(w, 0) + 1
    items = [(_a(w) if n == 1 else f"{n} {_plural(w)}") for w, n in counts.items()]
    if len(items) == 1:
        return items[0]
    return ", ".join(items[:-1]) + " and " + items[-1]


def describe(state: WorldState) -> str:
    """The natural-language state text (deterministic for a given state)."""
    v = scene_view(state)
    lay = state.layout
    out: list[str] = []
    out.append(
        "You are at the starting position." if v.place < 0 else f"You are at the {state.label(v.place)}."
    )
    held = v.held
    for i in v.visible:
        f = lay.flags[i]
        if i == held or not (f & (RECEPTACLE | OPENABLE | TOGGLEABLE)):
            continue
        name = lay.labels[i]
        inside = v.contents.get(i, ())
        if held in inside:
            inside = tuple(c for c in inside if c != held)
        states = []
        if f & OPENABLE:
            states.append("open" if state.bits[i] & OPEN else "closed")
        if f & TOGGLEABLE:
            states.append("on" if state.bits[i] & ON else "off")
        if f & OPENABLE:
            s = f"The {name} is {' and '.join(states)}"
            if inside:
                s += f", with {_list(state, inside)} inside"
            out.append(s + ".")
        elif inside:
            prefix = f"The {name} ({states[0]})" if states else f"The {name}"
            out.append(
                f"{prefix} has {_list(state, inside)} in it."
                if _is_container(lay.types[i])
                else f"{prefix} has {_list(state, inside)} on it."
            )
        elif states:
            out.append(f"The {name} is {states[0]}.")
        elif f & IS_STATIC and i == v.place:
            out.append(f"The {name} is empty.")
    if v.floor:
        out.append(f"On the floor: {_list(state, list(v.floor))}.")
    if held >= 0:
        s = f"The {_marked(state, held)} is held"
        held_inside = list(v.contents.get(held, ()))
        if held_inside:
            s += f", with {_list(state, held_inside)} in it"
        out.append(s + ".")
    else:
        out.append("Nothing is held.")
    return " ".join(out)


def _is_container(obj_type: str) -> bool:
    return obj_type in _CONTAINERS


# Receptacles one puts things *in* (the others have things *on* them).
_CONTAINERS = frozenset(
    (
        "SinkBasin",
        "BathtubBasin",
        "GarbageCan",
        "Cup",
        "Mug",
        "Bowl",
        "Pot",
        "Pan",
        "Box",
        "LaundryHamper",
        "Drawer",
        "Cabinet",
        "Fridge",
        "Microwave",
        "Safe",
    )
)
