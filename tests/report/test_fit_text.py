"""Label fitting: bisection gives the old one-character-at-a-time result, and long texts stay cheap."""

from __future__ import annotations

import random
import time

from PIL import Image, ImageDraw

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.loop.session import EpisodeSession
from votabench.world.render import default_font, fit_text


def _reference_fit(draw: ImageDraw.ImageDraw, text: str, font, width: float) -> str:
    """The previous algorithm, kept here as the specification: drop one character at a time."""
    text = " ".join(text.split())
    if draw.textlength(text, font=font) <= width:
        return text
    while text and draw.textlength(text + "…", font=font) > width:
        text = text[:-1]
    return text + "…"


WORDS = [
    *("find", "pick up", "the", "counter top", "apple", "Fridge", "failed because", "Cannot", "find"),
    *("ButterKnife", "is not visible because it is in", "W", "i", "...", "x3", "é", "—", "microwave"),
]


def test_bisection_equals_the_old_algorithm_on_ordinary_labels() -> None:
    draw = ImageDraw.Draw(Image.new("RGB", (8, 8)))
    rng = random.Random(7)
    checked = 0
    for size in (7, 9, 12, 15, 19):
        font = default_font(size)
        for _ in range(60):
            text = " ".join(rng.choice(WORDS) for _ in range(rng.randint(0, 14)))
            if rng.random() < 0.2:
                text = "\n" + text.replace(" ", "  \t", 2) + " \n"  # raw step texts may hold newlines
            width = rng.choice([0, 1, 5, 20, 60, 120, 200.5, 300, 430])
            assert fit_text(draw, text, font, width) == _reference_fit(draw, text, font, width), (text, width)
            checked += 1
    assert checked == 300


def test_a_4000_character_text_fits_at_once() -> None:
    draw = ImageDraw.Draw(Image.new("RGB", (8, 8)))
    font = default_font(19)
    text = "find " + "a" * 3995
    t0 = time.perf_counter()
    out = fit_text(draw, text, font, 428)
    elapsed = time.perf_counter() - t0
    assert out.endswith("…") and draw.textlength(out, font=font) <= 428
    assert out == _reference_fit(draw, text[:400], font, 428)  # the old result, computed on a prefix
    assert elapsed < 5.0, elapsed  # generous: the old algorithm took over a minute for one frame


def test_a_4000_character_step_renders_through_a_session() -> None:
    episode = load_episodes("seen")[0]
    backend = SymbolicBackend(observation="image")
    session = EpisodeSession(backend, episode)
    session.reset()
    t0 = time.perf_counter()
    session.step("find " + "counter top " * 333)  # 4,000 characters, the action space's order of size
    session.step("pick up " + "x" * 4000)
    assert time.perf_counter() - t0 < 10.0  # generous bound; see benchmarks/bench_render.py
    assert session.observation.image is not None
    assert backend.state.n_steps == session.n_outputs == 2
