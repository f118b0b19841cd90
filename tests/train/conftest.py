"""Tiny real models (from the models engineer's factory) and small data directories for trainer tests."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from votabench.runs.training_data import DataWriter, action_pair, sft_row, state_pair, user_turn
from votabench.vocab import PROMPT_SKILLS

OBJECTS = ("apple", "mug", "fridge", "microwave", "knife", "bowl", "plate", "tomato")
SKILLS = PROMPT_SKILLS


def answer(rng: random.Random, good: bool) -> str:
    obj = rng.choice(OBJECTS)
    skill = rng.choice(SKILLS)
    why = "the goal needs it next" if good else "maybe this helps"
    return f"Reasoning: {why}.\nAction: {skill}\nObject: {obj}"


def write_data(out: Path, n_action: int, n_state: int, images: bool, n_sft: int = 0, seed: int = 0) -> Path:
    """A data directory in the project's format, as the collector writes it."""
    from PIL import Image

    rng = random.Random(seed)
    with DataWriter(out) as w:
        for i in range(max(n_action, n_state, n_sft)):
            imgs = []
            if images:
                size = (56 + 28 * (i % 2), 56 + 28 * (i % 3 == 0))
                imgs = [w.save_image(Image.new("RGB", size, (30 * i % 255, 90, 160)), f"ep{i}_s{i % 4}.png")]
            goal = f"Goal: put a {rng.choice(OBJECTS)} in the {rng.choice(OBJECTS)}. Previous: find apple"
            prompt = user_turn(goal + " " * (i % 3) + ". Generate the next step.", n_images=len(imgs))
            good = answer(rng, True)
            if i < n_action:
                w.write(action_pair(f"ep{i}", i % 4, prompt, good, answer(rng, False), images=imgs))
            if i < n_state:
                sp = user_turn(
                    f"Step: open {rng.choice(OBJECTS)}. Describe the current and the next state.", len(imgs)
                )
                cur = f"Current State: the {rng.choice(OBJECTS)} is on the counter top."
                w.write(
                    state_pair(
                        f"ep{i}",
                        i % 4,
                        sp,
                        f"{cur}\nNext State: the fridge is open.",
                        f"{cur}\nNext State: the {rng.choice(OBJECTS)} is held{'.' * (1 + i % 3)}",
                        images=imgs,
                    )
                )
            if i < n_sft:
                w.write(sft_row(f"ep{i}", i % 4, prompt, good, images=imgs))
    return out


@pytest.fixture(scope="session")
def tiny_text(tmp_path_factory) -> Path:
    from votabench_hf.tiny import build_tiny_text_model

    return build_tiny_text_model(tmp_path_factory.mktemp("tiny") / "text")


@pytest.fixture(scope="session")
def tiny_vlm(tmp_path_factory) -> Path:
    from votabench_hf.tiny import build_tiny_vlm

    return build_tiny_vlm(tmp_path_factory.mktemp("tiny") / "vlm")


@pytest.fixture(scope="session")
def make_data():
    """:func:`write_data` for tests that need data of their own (``from conftest import`` is ambiguous
    when several test folders with a conftest are collected together)."""
    return write_data


@pytest.fixture(scope="session")
def text_data(tmp_path_factory) -> Path:
    return write_data(
        tmp_path_factory.mktemp("data") / "text", n_action=12, n_state=6, images=False, n_sft=12
    )


@pytest.fixture(scope="session")
def vlm_data(tmp_path_factory) -> Path:
    return write_data(tmp_path_factory.mktemp("data") / "vlm", n_action=6, n_state=4, images=True, n_sft=6)
