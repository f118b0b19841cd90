"""The schematic observation: deterministic pixels, and different states give different pictures."""

from __future__ import annotations

import pytest
from PIL import Image

from votabench.data import load_episodes, load_scene
from votabench.world.layout import build_world
from votabench.world.render import Item, View, draw_view, render_observation, view_of
from votabench.world.rules import Rules

FREE = Rules.resolve("reference:initial_state=free")  # layouts without the plan dry run


@pytest.fixture(scope="module")
def world():
    ep = load_episodes("seen")[0]
    return build_world(ep, load_scene(ep.scene), 0, FREE)


def _place_with(state, pred):
    for p in range(state.layout.start):
        state.agent = p
        if pred(view_of(state)):
            return p
    raise AssertionError("no place in this layout matches")


def test_same_state_same_pixels(world):
    a, b = world.new_state(FREE), world.new_state(FREE)
    _place_with(a, lambda v: len(v.visible) >= 2)
    b.agent = a.agent
    ia, ib = render_observation(a, "find counter top"), render_observation(b, "find counter top")
    assert ia.size == (448, 448) and ia.mode == "RGB"
    assert ia.tobytes() == ib.tobytes()


def test_different_states_differ(world):
    s = world.new_state(FREE)
    _place_with(s, lambda v: len(v.visible) >= 2)
    base = render_observation(s, "find x", step_index=1).tobytes()
    assert render_observation(s, "find y", step_index=1).tobytes() != base  # the step text is drawn
    assert render_observation(s, "find x", step_index=2).tobytes() != base  # so is its index
    other = world.new_state(FREE)
    _place_with(other, lambda v: v.place is not None and v.place.label != view_of(s).place.label)
    assert render_observation(other, "find x", step_index=1).tobytes() != base  # another place
    # hold a visible pickupable object: it leaves the place and appears in the hand
    from votabench.world.state import HELD, PICKUP

    i = next(j for j in s.visible_objects() if s.layout.flags[j] & PICKUP and s.loc[j] >= 0)
    s.loc[i], s.held = HELD, i
    v = view_of(s, "pick up it", 2)
    assert v.held is not None and v.held.label == s.label(i)
    assert render_observation(s, "find x", step_index=1).tobytes() != base


def test_closed_container_hides_its_contents():
    from votabench.world.state import OPEN, OPENABLE

    for ep in load_episodes("seen")[:40]:  # find a layout with a filled container at a place
        s = build_world(ep, load_scene(ep.scene), 0, FREE).new_state(FREE)
        found = [
            (p, s.layout.place_object[p])
            for p in range(s.layout.start)
            if s.layout.flags[s.layout.place_object[p]] & OPENABLE and s.contents(s.layout.place_object[p])
        ]
        if found:
            break
    p, r = found[0]
    s.agent = p
    inside = {s.label(i) for i in s.contents(r)}
    s.bits[r] &= ~OPEN
    closed = view_of(s)
    img_closed = render_observation(s, "find it", step_index=1).tobytes()
    s.bits[r] |= OPEN
    opened = view_of(s)
    assert (closed.place.tags[0], opened.place.tags[0]) == ("closed", "open")
    assert inside <= {it.label.split(" x")[0] for it in opened.visible}
    assert len(opened.visible) > len(closed.visible)
    assert render_observation(s, "find it", step_index=1).tobytes() != img_closed


def test_draw_view_scales_and_groups():
    v = View(
        place=Item("fridge", ("open",)), visible=(Item("apple slice x3", ("cooled",)),), held=Item("mug")
    )
    img = draw_view(v, (224, 224))
    assert isinstance(img, Image.Image) and img.size == (224, 224)
    assert draw_view(v, (224, 224)).tobytes() == img.tobytes()


def test_backend_image_observations_follow_the_world():
    """SymbolicBackend(observation="image") attaches a frame per step; random steps never break it."""
    import random

    from votabench.backends.symbolic import SymbolicBackend

    ep = load_episodes("seen")[0]
    backend = SymbolicBackend(observation="image")
    obs = backend.reset(ep, 0)
    assert obs.image is not None and obs.image.size == (448, 448)
    words = list(obs.object_words)
    rng = random.Random(0)
    skills = ["find", "pick up", "put down", "open", "close", "turn on", "turn off", "slice"]
    prev = obs.image.tobytes()
    for k in range(60):
        text = f"{rng.choice(skills)} {rng.choice(words)}" if k % 10 else "wash the cat"
        res = backend.step(text)
        img = res.observation.image
        assert img is not None and img.size == (448, 448)
        cur = img.tobytes()
        assert cur != prev  # at least the step banner changes
        prev = cur
    # the frame shows what the state holds: re-rendering the same state gives the same pixels
    assert render_observation(backend.state, text).tobytes() == prev


def test_draws_with_the_bitmap_fallback_font(monkeypatch):
    # Pillow built without FreeType gives the bitmap font, which has no ``size``: it is measured instead.
    from PIL import ImageFont

    from votabench.world import render

    bitmap = ImageFont.load_default_imagefont()
    monkeypatch.setattr(render, "default_font", lambda size: bitmap)
    render._card.cache_clear()  # cards drawn with the real font must not be reused
    v = View(
        place=Item("fridge", ("open",)),
        visible=(Item("apple", ("cooled",), (Item("knife"),)),),
        held=Item("mug"),
        last_step="find fridge",
        extra=("3 more objects",),
    )
    img = draw_view(v, (224, 224))
    render._card.cache_clear()
    assert img.size == (224, 224) and len(img.getcolors(1 << 16) or ()) > 2
