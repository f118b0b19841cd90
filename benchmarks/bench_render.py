"""Cost of one rendered observation (``votabench.world.render``), measured side by side in one run.

Part 1 renders the busiest place of many episodes' layouts and times: reading the state into a View,
drawing it at 448x448 and 224x224, the whole ``render_observation`` with a new step banner each frame
(object cards and the fonts' glyph masks are kept; also timed with both cleared before every frame),
and encoding the frame as PNG: ``votabench.world.png.encode_png`` (what an HTTP VLM policy sends) beside
Pillow's encoder at zlib level 1. Part 2 replays the upstream expert plans on the symbolic backend with
``observation="none" | "text" | "image"``: what images cost per step end to end. Part 3 fits long step
texts into the banner (``fit_text``): the bisection against the former one-character-at-a-time loop
(kept here for the comparison), and a whole frame whose step text has 4,000 characters.
Prints tables; docs/performance.md (## Rendering) records them.

    python benchmarks/bench_render.py [--episodes 60] [--repeat 5] [--skip-old]
"""

from __future__ import annotations

import argparse
import io
import statistics
import time

from votabench.data import load_episodes, load_scene
from votabench.world.layout import build_world
from votabench.world.png import encode_png
from votabench.world.render import _card, default_font, draw_view, fit_text, render_observation, view_of
from votabench.world.rules import Rules


def _states(n: int):
    rules = Rules.resolve("reference")
    out = []
    for ep in load_episodes("seen")[:n]:
        s = build_world(ep, load_scene(ep.scene), 0, rules).new_state(rules)
        # the busiest place of the layout: the most cards to draw
        best = max(range(s.layout.start), key=lambda p: sum(s.site(i) == p for i in range(len(s.loc))))
        s.agent = best
        out.append(s)
    return out


def _time(fn, items, repeat: int) -> float:
    """Median over ``repeat`` passes of the mean seconds per item."""
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for it in items:
            fn(it)
        runs.append((time.perf_counter() - t0) / len(items))
    return statistics.median(runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skip-old", action="store_true", help="do not time the former fit_text (slow)")
    args = ap.parse_args()
    states = _states(args.episodes)
    views = [view_of(s, "find counter top", 1) for s in states]
    render_observation(states[0], "warm up")  # font loading is cached after the first call

    counter = iter(range(10**9))

    def fresh_banner(state):  # the step banner ("<t>:<step>") differs from frame to frame, as in a run
        render_observation(state, "find counter top", step_index=next(counter))

    def cold(state):  # every object card and every text drawn afresh (the first frame at a new place)
        _card.cache_clear()
        for size in {19, 15, 12}:
            font = default_font(size)
            for kept in (font.getmask2, font.getlength):
                getattr(kept, "cache_clear", lambda: None)()
        fresh_banner(state)

    def png_pillow(img):
        img.save(io.BytesIO(), format="PNG", compress_level=1)

    imgs = [draw_view(v) for v in views]
    rows = [
        ("view_of(state)", _time(lambda s: view_of(s, "find counter top", 1), states, args.repeat)),
        ("draw_view 448x448", _time(lambda v: draw_view(v, (448, 448)), views, args.repeat)),
        ("draw_view 224x224", _time(lambda v: draw_view(v, (224, 224)), views, args.repeat)),
        ("render_observation 448x448", _time(fresh_banner, states, args.repeat)),
        ("  same, no card or text kept", _time(cold, states, args.repeat)),
        ("PNG encode_png (what is sent)", _time(encode_png, imgs, args.repeat)),
        ("PNG Pillow, zlib level 1", _time(png_pillow, imgs, args.repeat)),
    ]
    ref = rows[3][1]
    n_cards = statistics.mean(len(v.visible) for v in views)
    print(f"{len(states)} layouts (the busiest place of each, {n_cards:.1f} cards on average)")
    print(f"median of {args.repeat} passes")
    print(f"{'operation':<34} {'ms / frame':>11} {'frames/s':>10} {'vs render':>10}")
    for name, sec in rows:
        print(f"{name:<34} {sec * 1e3:>11.3f} {1 / sec:>10.0f} {sec / ref:>9.2f}x")
    replay_table(args.episodes)
    long_text_table(states[0], args.repeat, not args.skip_old)


def _old_fit(draw, text: str, font, width: float) -> str:
    """fit_text before the bisection: one character off per measurement (quadratic in the length)."""
    text = " ".join(text.split())
    if draw.textlength(text, font=font) <= width:
        return text
    while text and draw.textlength(text + "…", font=font) > width:
        text = text[:-1]
    return text + "…"


def long_text_table(state, repeat: int, old: bool) -> None:
    from PIL import Image, ImageDraw

    draw = ImageDraw.Draw(Image.new("RGB", (8, 8)))
    font, width = default_font(19), 428  # the banner of a 448x448 frame
    print("\nfitting a step text into the 448x448 banner (one call)")
    print(f"{'text length':>12} {'fit_text ms':>12} {'former loop ms':>15}")
    for n in (100, 500, 1000, 2000, 4000):
        text = ("find " + "counter top " * 400)[:n]
        new = _time(lambda t: fit_text(draw, t, font, width), [text], repeat)
        before = _time(lambda t: _old_fit(draw, t, font, width), [text], 1) if old and n <= 2000 else None
        shown = f"{before * 1e3:>15.1f}" if before is not None else f"{'(not timed)':>15}"
        print(f"{n:>12} {new * 1e3:>12.3f} {shown}")
    step = "find " + "counter top " * 333  # 4,000 characters
    frame = _time(lambda s: render_observation(s, step), [state], repeat)
    short = _time(lambda s: render_observation(s, "find counter top"), [state], repeat)
    print(
        f"render_observation, 4,000-character step: {frame * 1e3:.2f} ms (short step: {short * 1e3:.2f} ms)"
    )


def _replay(observation: str, episodes) -> tuple[int, float]:
    from votabench.backends.symbolic import SymbolicBackend

    backend = SymbolicBackend(observation=observation)
    for ep in episodes:  # build (and cache) the layouts outside the timing
        backend.initial_world(ep, 0)
    n, t0 = 0, time.perf_counter()
    for ep in episodes:
        backend.reset(ep, 0)
        for step in ep.expert_plan:
            backend.step(step)
            n += 1
    return n, time.perf_counter() - t0


def replay_table(n_episodes: int) -> None:
    episodes = load_episodes("seen")[:n_episodes]
    rows = [(mode, *_replay(mode, episodes)) for mode in ("none", "text", "image")]
    base = rows[1][2] / rows[1][1]
    print(f"\nexpert-plan replay on the symbolic backend, {len(episodes)} seen episodes")
    print(f"{'observation':<12} {'steps':>7} {'steps/s':>10} {'ms / step':>10} {'vs text':>8}")
    for mode, n, sec in rows:
        print(f"{mode:<12} {n:>7} {n / sec:>10.0f} {sec / n * 1e3:>10.3f} {sec / n / base:>7.1f}x")


if __name__ == "__main__":
    main()
