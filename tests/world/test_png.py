"""The observation PNG encoder: lossless, any decoder reads it, about the size of Pillow's level 1."""

from __future__ import annotations

import io

import pytest
from PIL import Image

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.world.png import encode_png
from votabench.world.render import render_observation


def _observations(n: int) -> list[Image.Image]:
    out = []
    for e in load_episodes("seen")[:n]:
        b = SymbolicBackend()
        b.reset(e)
        out.append(render_observation(b.state, "find apple", step_index=1))
    return out


@pytest.fixture(params=["isal", "zlib"])
def deflate(request, monkeypatch):
    """Both deflates: ISA-L's where the wheel is installed (the openai extra), the standard library's."""
    import zlib

    from votabench.world import png

    if request.param == "zlib":
        monkeypatch.setattr(png, "_deflate", zlib)
    else:
        isal_zlib = pytest.importorskip("isal.isal_zlib")  # installed with the dev extra
        monkeypatch.setattr(png, "_deflate", isal_zlib)
    return request.param


def test_rendered_observations_decode_to_the_same_pixels_at_about_pillows_size(deflate):
    for img in _observations(6):
        data = encode_png(img)
        back = Image.open(io.BytesIO(data))
        back.load()  # checks every chunk's CRC and the zlib stream
        assert back.mode == "RGB" and back.size == img.size and back.tobytes() == img.tobytes()
        pillow = io.BytesIO()
        img.save(pillow, format="PNG", compress_level=1)
        assert len(data) < 1.5 * len(pillow.getvalue())


@pytest.mark.parametrize("mode", ["L", "RGB", "RGBA", "P", "1"])
def test_every_mode_round_trips(mode, deflate):
    import numpy as np

    rng = np.random.default_rng(0)
    img = Image.fromarray(rng.integers(0, 256, (7, 5, 3), dtype=np.uint8), "RGB").convert(mode)
    back = Image.open(io.BytesIO(encode_png(img)))
    assert back.convert("RGBA").tobytes() == img.convert("RGBA").tobytes()


def test_kept_glyph_masks_draw_the_pixels_a_fresh_font_draws(monkeypatch):
    """The frame's fonts keep their masks (a frame's texts repeat); drawing with a font that keeps none
    gives the very same pixels, on first draw and on a cache hit alike."""
    from PIL import ImageFont

    from votabench.world import render

    frames = _observations(4)
    again = _observations(4)  # drawn from the kept masks
    assert [f.tobytes() for f in frames] == [f.tobytes() for f in again]
    assert render.default_font(15).getmask2.cache_info().hits > 0  # type: ignore[attr-defined]
    monkeypatch.setattr(render, "default_font", lambda size: ImageFont.load_default(size=size))
    render._card.cache_clear()
    try:
        fresh = _observations(4)
    finally:
        render._card.cache_clear()
    assert [f.tobytes() for f in fresh] == [f.tobytes() for f in frames]


@pytest.mark.parametrize("level", [0, 1, 6, 9])
def test_every_level_gives_a_zlib_stream(level, deflate):
    import zlib

    from votabench.world.png import compress

    data = bytes(range(256)) * 400 + b"\0" * 50_000
    assert zlib.decompress(compress(data, level)) == data


def test_a_kept_method_still_takes_unhashable_arguments_and_keeps_its_own_errors():
    from votabench.world.render import _kept

    calls = []

    def method(text, features=None):
        calls.append(text)
        if text == "bad":
            raise TypeError("the method's own error")
        return len(text) + len(features or [])

    kept = _kept(method, 4)
    assert kept("apple") == 5 and kept("apple") == 5 and calls == ["apple"]  # the second call was kept
    assert kept("apple", features=["-liga"]) == 6 and calls == ["apple", "apple"]  # a list: not kept
    with pytest.raises(TypeError, match="own error"):
        kept("bad")
