"""The recipe of training data and of the checkpoints trained on it (:mod:`votabench.policies.recipe`).

``votabench.json`` beside the weights (final model and every ``checkpoint-N``) holds the ``recipe`` of the
data: how its planner prompts were made (prompt mode, built-in template and its world and hash) and the
observation mode. The collector records it in ``DATA/collect/manifest.json``; a D²PO run from an SFT
checkpoint on data that records none inherits the base model's, and data whose recipe contradicts the
base model's is refused. ``--policy hf`` and ``votabench eval`` read it back with
:func:`votabench.policies.recipe.read_checkpoint_recipe`. No ML framework here.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from typing import Any

from votabench.policies.prompts import MODES, PLANNER_PLACEHOLDERS, WORLDS, builtin_template
from votabench.policies.recipe import (
    CHECKPOINT_FILE,
    COLLECT_MANIFEST,
    Recipe,
    collected_observation,
    collected_recipe,
    read_checkpoint_recipe,
)
from votabench.runs.training_data import count_image_parts, message_text
from votabench_d2po.options import ConfigError

__all__ = ["CHECKPOINT_FILE", "SCHEMA", "checkpoint_meta", "data_recipe", "read_checkpoint_meta"]

SCHEMA = "votabench.checkpoint/2"  # 2: the data's ``recipe`` (1: top-level prompt_mode / observation)
SAMPLE = 50  # planner rows looked at to tell the template of data collected before recipes


def data_recipe(rows: Sequence[Any], data: str | Path) -> Recipe | None:
    """The recipe of training data (``rows``: ``Row`` objects or dicts read from ``data``).

    The one the collector recorded in ``DATA/collect/manifest.json``. Data from before recipes (no
    recipe recorded) is migrated: the built-in planner template, of either world, that its rows were
    filled from, and the collector's observation mode (else told by the rows: images or not, in the
    template's world). None when the rows have no planner prompt (state pairs only).
    """
    folder = Path(data) if Path(data).is_dir() else Path(data).parent
    recorded = collected_recipe(folder)
    return recorded if recorded is not None else _migrated(rows, folder)


@cache
def _template_pattern(mode: str, world: str) -> re.Pattern[str]:
    """A built-in template as a regex: its fixed text literally, each placeholder as any text."""
    text = builtin_template(mode, world)
    parts = re.split(r"\{(?:" + "|".join(PLANNER_PLACEHOLDERS) + r")\}", text)
    return re.compile(".*?".join(re.escape(p) for p in parts), re.S)


def builtin_template_of(text: str) -> tuple[str, str] | None:
    """(mode, world) of the built-in planner template ``text`` was filled from, or None."""
    for world in WORLDS:
        for mode in MODES:
            pattern = _template_pattern(mode, world)
            if pattern.fullmatch(text) or pattern.fullmatch(text.strip()):
                return mode, world
    return None


def _planner_prompt(row: dict[str, Any]) -> list[dict[str, Any]] | None:
    """The prompt messages of an SFT row or an action pair (state pairs have no planner prompt)."""
    if "messages" in row:
        return list(row["messages"][:-1])
    if row.get("kind", "action") == "action":
        return row.get("prompt")
    return None


def _migrated(rows: Sequence[Any], folder: Path) -> Recipe | None:
    """The recipe of data written before recipes, told from a sample of its planner prompts."""
    templates: Counter[tuple[str, str] | None] = Counter()
    with_images = seen = 0
    for r in rows:
        prompt = _planner_prompt(getattr(r, "data", r))
        if not prompt:
            continue
        seen += 1
        with_images += count_image_parts(prompt) > 0
        user = [m for m in prompt if m.get("role") == "user"]
        templates[builtin_template_of(message_text(user[-1:])) if user else None] += 1
        if seen >= SAMPLE:
            break
    if not seen:
        return None
    found = templates.most_common(1)[0][0]
    observation = collected_observation(folder)
    if found is None:
        return Recipe.unknown_prompts(observation or ("image" if with_images else "text"))
    mode, world = found
    if observation is None:  # the observation mode that gives this world, with or without images
        observation = {("text", True): "both", ("text", False): "text", ("image", True): "image"}.get(
            (world, bool(with_images)), "none"
        )
    return Recipe.builtin(mode, observation, world)


def read_checkpoint_meta(path: str | Path) -> dict[str, Any]:
    """A checkpoint's ``votabench.json`` as it is ({} when absent or unreadable): the run definition it
    records, for resuming. Its recipe is read with
    :func:`votabench.policies.recipe.read_checkpoint_recipe`."""
    try:
        info = json.loads((Path(path) / CHECKPOINT_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


def resolve_recipe(data: Recipe | None, data_path: str | Path, base_model: str | Path) -> Recipe | None:
    """The recipe of a model trained on ``data`` from ``base_model``: the data's, else the base model's
    (a D²PO run from an SFT checkpoint on pairs that record none, or whose prompts are no built-in
    template, keeps the SFT prompt). Data whose recipe contradicts the base model's is refused: the model
    would learn two prompts and be scored with one."""
    base = read_checkpoint_recipe(base_model) if Path(base_model).is_dir() else None
    if data is None or base is None:
        return data or base
    conflicts = data.conflicts(base)
    if conflicts:
        raise ConfigError(
            f"the data's {' and '.join(conflicts)} differ from the base model's: {data_path} records "
            f"{data.describe()} (its {COLLECT_MANIFEST}), {base_model} was trained with {base.describe()} "
            f"(its {CHECKPOINT_FILE}). Train on data collected with the base model's settings, or from a "
            "base model that records no recipe"
        )
    return base if data.prompt_mode is None else data


def checkpoint_meta(recipe: Recipe | None, base_model: str | Path, method: str) -> dict[str, Any]:
    """The ``votabench.json`` of a checkpoint trained from ``base_model`` with ``recipe`` (see
    :func:`resolve_recipe`)."""
    return {
        "schema": SCHEMA,
        "method": method,
        "base_model": str(Path(base_model).resolve()),
        "recipe": recipe.model_dump(mode="json") if recipe is not None else None,
    }
