"""A schematic picture of the agent's place: what a vision-language planner sees instead of a THOR frame.

The picture shows the receptacle or location the agent stands at (its last ``find``), the objects
visible there with their names and states (open/closed, on/off, heated/cooled/cleaned, on the floor;
slices by name, ``apple slice x3``), what lies inside visible containers, the held object, and the
last step written on it as ``<t>:<step>``, the way the reference evaluator draws it on its frames.

Two layers: :func:`view_of` reads the simulator state into a small :class:`View` (the only part that
knows the state API), and :func:`draw_view` draws a View. Pure PIL with the bundled default font, no
randomness: the same state and step give the same pixels (for a given Pillow build).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any, TypeVar

from PIL import Image, ImageDraw, ImageFont

from votabench.world import facts
from votabench.world.state import FLOOR_BASE

T = TypeVar("T")

if TYPE_CHECKING:
    from PIL.ImageFont import FreeTypeFont
    from PIL.ImageFont import ImageFont as BitmapFont

    from votabench.world.state import WorldState

    Font = FreeTypeFont | BitmapFont

BG = (246, 244, 239)
INK = (40, 40, 46)
MUTED = (118, 118, 128)
PLACE_FILL = (226, 221, 208)
PLACE_EDGE = (150, 140, 118)
HAND_FILL = (214, 228, 244)
OK = (46, 125, 50)
BAD = (198, 40, 40)
TAG_COLOURS = {
    "open": (30, 136, 229),
    "closed": (96, 110, 125),
    "on": (245, 166, 35),
    "off": (96, 110, 125),
    "sliced": (142, 68, 173),
    "heated": (229, 57, 53),
    "cooled": (3, 155, 229),
    "cleaned": (0, 150, 136),
}


@dataclass(frozen=True)
class Item:
    """One object as drawn: its name, its state tags and what it holds (one level shown)."""

    label: str
    tags: tuple[str, ...] = ()
    contents: tuple[Item, ...] = ()


@dataclass(frozen=True)
class View:
    """What the picture shows. ``place`` is None before the first ``find`` (the agent's start)."""

    place: Item | None
    visible: tuple[Item, ...] = ()
    held: Item | None = None
    step_index: int = 0
    last_step: str | None = None
    last_success: bool | None = None
    extra: tuple[str, ...] = field(default=())  # e.g. "3 more objects" when the place is crowded


# --------------------------------------------------------------------------------------------- fonts
@lru_cache(maxsize=8)
def default_font(size: int) -> Font:
    try:
        font = ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()
    return _memoized(font) if isinstance(font, ImageFont.FreeTypeFont) else font


def _memoized(font: FreeTypeFont) -> FreeTypeFont:
    """``font`` with its glyph masks and text widths kept (this process's fonts only): rasterising a text
    was 60 % of a frame, and a frame's texts but its step banner repeat from frame to frame. ``draw.text``
    asks the font for the mask and draws it as before, so the pixels are the same; masks are only read."""
    # A mask is one byte a pixel: a 448-wide banner about 9 kB, so at most about 10 MB per font size.
    font.getmask2 = _kept(font.getmask2, 1024)  # type: ignore[method-assign]
    font.getlength = _kept(font.getlength, 8192)  # type: ignore[method-assign]
    return font


def _kept(method: Callable[..., T], size: int) -> Callable[..., T]:
    """``method`` with its ``size`` latest results kept; a call with an unhashable argument (a list of
    OpenType ``features``, which votabench never passes) goes straight to it."""
    cached = lru_cache(maxsize=size)(method)

    def call(*args: Any, **kwargs: Any) -> T:
        try:
            return cached(*args, **kwargs)
        except TypeError:
            if all(_hashable(a) for a in (*args, *kwargs.values())):
                raise  # the method's own error
            return method(*args, **kwargs)

    call.cache_info = cached.cache_info  # type: ignore[attr-defined]
    call.cache_clear = cached.cache_clear  # type: ignore[attr-defined]
    return call


def _hashable(value: Any) -> bool:
    try:
        hash(value)
    except TypeError:
        return False
    return True


def _px(font: Font) -> float:
    """The font's pixel height: the bitmap fallback font has no ``size``, so it is measured."""
    if isinstance(font, ImageFont.FreeTypeFont):
        return font.size
    _, top, _, bottom = font.getbbox("Ag")
    return bottom - top


def _text_w(draw: ImageDraw.ImageDraw, text: str, font: Font) -> float:
    return draw.textlength(text, font=font)


def fit_text(draw: ImageDraw.ImageDraw, text: str, font: Font, width: float) -> str:
    """``text`` cut with an ellipsis to fit ``width`` pixels: the longest prefix that fits with ``…``.

    Found by galloping, then bisection, over the prefix length (a step text can be 4,096 characters:
    measuring one prefix per character was quadratic, a minute per frame). The text is capped at
    ``2·width + 2`` characters before anything is measured: printable characters are at least half a
    pixel wide at the smallest size drawn, so no more than that could be shown.
    """
    text = " ".join(text.split())  # one line: a raw step text may hold newlines, which textlength rejects
    cap = 2 * max(0, math.ceil(width)) + 2
    if len(text) > cap:
        text = text[:cap]
    elif _text_w(draw, text, font) <= width:
        return text
    lo, hi = 0, len(text)  # the longest k with text[:k] + "…" fitting (0 if none does) is in [lo, hi]
    probe = 16  # gallop first: only prefixes up to twice the answer's length are ever measured
    while probe < hi:
        if _text_w(draw, text[:probe] + "…", font) > width:
            hi = probe - 1
            break
        lo, probe = probe, 2 * probe
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if _text_w(draw, text[:mid] + "…", font) <= width:
            lo = mid
        else:
            hi = mid - 1
    return text[:lo] + "…"


@lru_cache(maxsize=512)
def _swatch(label: str) -> tuple[int, int, int]:
    """A stable colour per object name (crc32, not hash(): the same on every run and machine)."""
    h = zlib.crc32(label.split(" ")[0].encode())
    return (90 + h % 140, 90 + (h >> 8) % 140, 90 + (h >> 16) % 140)


# --------------------------------------------------------------------------------------------- draw
def _draw_tags(
    draw: ImageDraw.ImageDraw, x: float, y: float, tags: tuple[str, ...], font: Font, right: float
) -> None:
    for tag in tags:
        w = _text_w(draw, tag, font) + 8
        if x + w > right:
            break
        draw.rounded_rectangle((x, y, x + w, y + _px(font) + 4), radius=4, fill=TAG_COLOURS.get(tag, MUTED))
        draw.text((x + 4, y + 1), tag, fill=(255, 255, 255), font=font)
        x += w + 3


@lru_cache(maxsize=512)  # about 36 kB per card at 448x448: at most ~20 MB
def _card(item: Item, w: int, h: int, s: float) -> Image.Image:
    """One object card, drawn once per (item, size) and pasted: cards repeat from frame to frame."""
    img = Image.new("RGB", (w, h), PLACE_FILL)
    draw = ImageDraw.Draw(img)
    name_f, tag_f = default_font(max(8, round(15 * s))), default_font(max(7, round(12 * s)))
    draw.rounded_rectangle(
        (0, 0, w - 1, h - 1), radius=round(6 * s), fill=(255, 255, 255), outline=(190, 186, 176)
    )
    sw = round(14 * s)
    pad = round(6 * s)
    draw.ellipse((pad, pad, pad + sw, pad + sw), fill=_swatch(item.label))
    draw.text(
        (2 * pad + sw, pad - 1), fit_text(draw, item.label, name_f, w - 3 * pad - sw), fill=INK, font=name_f
    )
    ty = pad + sw + round(3 * s)
    _draw_tags(draw, pad, ty, item.tags, tag_f, w - pad)
    if item.contents:
        inside = "holds: " + ", ".join(c.label for c in item.contents)
        cy = ty + (_px(tag_f) + round(7 * s) if item.tags else 0)
        draw.text((pad, cy), fit_text(draw, inside, tag_f, w - 2 * pad), fill=MUTED, font=tag_f)
    return img


def draw_view(view: View, size: tuple[int, int] = (448, 448)) -> Image.Image:
    """Draw a View; layout scales with ``size`` (designed at 448x448)."""
    width, height = size
    s = min(width, height) / 448
    img = Image.new("RGB", size, BG)
    draw = ImageDraw.Draw(img)
    pad = round(10 * s)
    title_f, head_f, small_f = (
        default_font(max(9, round(19 * s))),
        default_font(max(8, round(15 * s))),
        default_font(max(7, round(12 * s))),
    )

    # The step banner, as the reference writes "<t>:<step>" on its frame.
    banner_h = round(34 * s)
    colour = INK if view.last_success is None else (OK if view.last_success else BAD)
    draw.rectangle((0, 0, width, banner_h), fill=colour)
    banner = (
        f"{view.step_index}:{view.last_step}" if view.last_step is not None else f"{view.step_index}: start"
    )
    draw.text(
        (pad, (banner_h - _px(title_f)) / 2 - 1),
        fit_text(draw, banner, title_f, width - 2 * pad),
        fill="white",
        font=title_f,
    )

    # The place: a big rounded area with the receptacle name and its state.
    hand_h = round(64 * s)
    top, bottom = banner_h + pad, height - hand_h - 2 * pad
    draw.rounded_rectangle(
        (pad, top, width - pad, bottom),
        radius=round(10 * s),
        fill=PLACE_FILL,
        outline=PLACE_EDGE,
        width=max(1, round(2 * s)),
    )
    if view.place is None:
        draw.text((2 * pad, top + pad), "at: the start position", fill=MUTED, font=head_f)
    else:
        draw.text(
            (2 * pad, top + pad),
            fit_text(draw, "at: " + view.place.label, head_f, width * 0.6),
            fill=INK,
            font=head_f,
        )
        tag_x = 2 * pad + _text_w(draw, "at: " + view.place.label, head_f) + 8
        _draw_tags(draw, min(tag_x, width * 0.62), top + pad, view.place.tags, small_f, width - 2 * pad)

    # Visible objects: a grid of cards.
    items = view.visible
    grid_top = top + pad + _px(head_f) + round(12 * s)
    area_w, area_h = width - 4 * pad, bottom - pad - grid_top - (_px(small_f) + 4 if view.extra else 0)
    cols = 2 if len(items) <= 6 else 3
    rows = max(1, -(-len(items) // cols))
    gap = round(6 * s)
    card_w = (area_w - (cols - 1) * gap) / cols
    card_h = min(round(60 * s), (area_h - (rows - 1) * gap) / rows) if items else 0
    for i, item in enumerate(items):
        r, c = divmod(i, cols)
        x0 = round(2 * pad + c * (card_w + gap))
        y0 = round(grid_top + r * (card_h + gap))
        card = _card(item, round(card_w), round(card_h), s * min(1.0, card_h / (60 * s)))
        img.paste(card, (x0, y0))
    if not items:
        draw.text((2 * pad, grid_top), "nothing visible here", fill=MUTED, font=small_f)
    if view.extra:
        draw.text(
            (2 * pad, bottom - pad - _px(small_f)),
            fit_text(draw, "; ".join(view.extra), small_f, area_w),
            fill=MUTED,
            font=small_f,
        )

    # The hand.
    hy = height - hand_h - pad
    draw.rounded_rectangle(
        (pad, hy, width - pad, height - pad), radius=round(10 * s), fill=HAND_FILL, outline=(150, 170, 200)
    )
    draw.text((2 * pad, hy + pad), "holding", fill=MUTED, font=small_f)
    if view.held is None:
        draw.text((2 * pad, hy + pad + _px(small_f) + 4), "nothing", fill=MUTED, font=head_f)
    else:
        hx = 2 * pad
        cy = hy + pad + _px(small_f) + 4
        sw = round(14 * s)
        draw.ellipse((hx, cy, hx + sw, cy + sw), fill=_swatch(view.held.label))
        label = view.held.label
        if view.held.contents:
            label += " (holds " + ", ".join(c.label for c in view.held.contents) + ")"
        label = fit_text(draw, label, head_f, width * 0.55)
        draw.text((hx + sw + 6, cy - 1), label, fill=INK, font=head_f)
        tag_x = hx + sw + 6 + _text_w(draw, label, head_f) + 8
        _draw_tags(draw, tag_x, cy, view.held.tags, small_f, width - 2 * pad)
    return img


# ------------------------------------------------------------------------------------ state -> view
MAX_ITEMS = 12  # cards drawn; the rest are counted in the footer


def _tags(state: WorldState, i: int) -> tuple[str, ...]:
    tags = state.tags(i)
    if state.loc[i] <= FLOOR_BASE:
        tags = (*tags, "on floor")
    return tags


def _group(items: list[Item]) -> list[Item]:
    """Identical items (three apple slices) become one card labelled with a count, in first-seen order."""
    counts: dict[Item, int] = {}
    for it in items:
        counts[it] = counts.get(it, 0) + 1
    return [it if n == 1 else Item(f"{it.label} x{n}", it.tags, it.contents) for it, n in counts.items()]


@lru_cache(maxsize=64)
def _same_spot_types(place_type: str) -> frozenset[str]:
    """Types that are one spot with the place: a sink and its basin, a bathtub and its basin."""
    parent = facts.BASIN_PARENT.get(place_type)
    basins = {b for b, p in facts.BASIN_PARENT.items() if p == place_type}
    return frozenset({place_type, *basins, *([parent] if parent else [])})


def view_of(state: WorldState, last_step: str | None = None, step_index: int | None = None) -> View:
    """What the agent sees: its place (the last ``find``), the visible objects there (contents of open or
    open-topped receptacles nested one level), and the held object."""
    place = state.place_object()
    held = state.held
    visible = state.visible_objects()
    hidden = {place, held, *(state.contents(held, nested=True) if held >= 0 else ())}
    same_spot = _same_spot_types(state.type_of(place)) if place >= 0 else frozenset()
    # the sink frame at its basin's place (and the like) is the place itself: drawn once, as the place
    shown = [
        i for i in visible if i not in hidden and not (state.type_of(i) in same_spot and not state.tags(i))
    ]
    shown_set = set(shown)
    inner: dict[int, list[Item]] = {}
    top: list[int] = []
    for i in shown:
        parent = state.parent(i)
        if parent in shown_set:
            inner.setdefault(parent, []).append(Item(state.label(i), _tags(state, i)))
        else:
            top.append(i)
    items = _group([Item(state.label(i), _tags(state, i), tuple(_group(inner.get(i, [])))) for i in top])
    extra = (f"+{len(items) - MAX_ITEMS} more objects here",) if len(items) > MAX_ITEMS else ()
    return View(
        place=None if place < 0 else Item(state.label(place), state.tags(place)),
        visible=tuple(items[:MAX_ITEMS]),
        held=None
        if held < 0
        else Item(
            state.label(held),
            _tags(state, held),
            tuple(_group([Item(state.label(c), _tags(state, c)) for c in state.contents(held)])),
        ),
        step_index=state.n_steps if step_index is None else step_index,
        last_step=last_step,
        last_success=None if last_step is None else state.last_success,
        extra=extra,
    )


def render_observation(
    state: WorldState,
    last_step: str | None = None,
    size: tuple[int, int] = (448, 448),
    step_index: int | None = None,
) -> Image.Image:
    """The schematic observation of ``state`` after ``last_step`` (drawn as ``<t>:<step>``; ``t`` is
    ``step_index``, by default the number of skill steps the state has executed)."""
    return draw_view(view_of(state, last_step, step_index), size)
