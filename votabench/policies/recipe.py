"""The prompt recipe: how a model's prompts are made, carried from collection through training to eval.

A model scored with another prompt than the one it learned answers nonsense (a text-world SFT model
shown the 800-token ICL prompt answers ``'\\n'``), so the recipe is written where the prompts are made
and copied forward, never guessed from the rows' text:

* the collector writes it into ``DATA/collect/manifest.json`` (``recipe``), beside the rows;
* the trainer copies the data's recipe into the ``votabench.json`` of every checkpoint it saves;
* ``--policy hf`` and ``votabench eval`` read a checkpoint's recipe through
  :func:`read_checkpoint_recipe` and use it where the user sets nothing (explicit options win);
* an eval run's ``manifest.json`` records the recipe it ran with (``recipe``).

A built-in template is named by its mode and *world* (``image``: the scene is the image; ``text``: the
observation text stands in for it), and the world follows from the observation mode exactly as a
:class:`~votabench.policies.prompts.PromptBuilder` picks it (:func:`world_of`).

Checkpoints written before recipes existed recorded ``prompt_mode`` and ``observation`` at the top of
their ``votabench.json``; :func:`read_checkpoint_recipe` migrates them. Old data (no recipe in its
manifest) is migrated by the trainer's reader, :func:`votabench_d2po.meta.data_recipe`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from votabench.errors import VotabenchError
from votabench.policies.prompts import (
    Mode,
    PromptError,
    World,
    builtin_template,
    load_template,
    normalize_mode,
    template_hash,
    template_name,
)
from votabench.vocab import OBSERVATION_MODES, ObservationMode

RECIPE_VERSION: Literal[1] = 1
CHECKPOINT_FILE = "votabench.json"  # beside a checkpoint's weights, written by `votabench train`
COLLECT_MANIFEST = Path("collect") / "manifest.json"  # in a data folder, written by `votabench collect`
CUSTOM = "custom"  # the template name of a user's template file (as PromptBuilder records it)


class RecipeError(VotabenchError, ValueError):
    """A recorded recipe that cannot be read; the message names the file."""


def world_of(observation: str) -> World:
    """The world of the built-in templates a run with ``observation`` gets: ``text`` when observations
    carry text (``text``, ``both``), ``image`` otherwise (as PromptBuilder picks it per input)."""
    return "text" if observation in ("text", "both") else "image"


class Recipe(BaseModel):
    """How the planner prompts of a data set, a checkpoint or a run are made.

    ``prompt_mode`` is None only for training rows whose prompts are not a built-in template (a user's
    own data); then the template fields are None too and only ``observation`` is known.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    version: Literal[1] = RECIPE_VERSION
    prompt_mode: Mode | None
    observation: ObservationMode
    template: str | None = None  # a built-in template's name (``sft-text``, ``icl``, ...) or ``custom``
    template_world: World | None = None  # the built-in template's world; None for a custom one
    template_sha256: str | None = None  # votabench.policies.prompts.template_hash of its text
    template_path: str | None = None  # a custom template's file

    @model_validator(mode="after")
    def _consistent(self) -> Recipe:
        known = self.prompt_mode is not None
        if known != (self.template is not None) or known != (self.template_sha256 is not None):
            raise ValueError("prompt_mode, template and template_sha256 are given together or not at all")
        if (self.template == CUSTOM) != (self.template_path is not None):
            raise ValueError("template_path is given exactly when template is 'custom'")
        if known and (self.template == CUSTOM) == (self.template_world is not None):
            raise ValueError("template_world is given exactly for a built-in template")
        return self

    @classmethod
    def builtin(cls, prompt_mode: str, observation: str, world: str | None = None) -> Recipe:
        """The built-in template of ``prompt_mode`` in ``world`` (default: the observation's world)."""
        mode = normalize_mode(prompt_mode)
        w = world or world_of(observation)
        return cls.model_validate(
            {
                "prompt_mode": mode,
                "observation": observation,
                "template": template_name(mode, w),
                "template_world": w,
                "template_sha256": template_hash(builtin_template(mode, w)),
            }
        )

    @classmethod
    def custom(cls, prompt_mode: str, observation: str, path: str | Path) -> Recipe:
        """A user's template (a file, or a built-in name as ``template=`` accepts it; read now, for its
        hash: a bad one raises PromptError)."""
        text = load_template(str(path))
        return cls.model_validate(
            {
                "prompt_mode": normalize_mode(prompt_mode),
                "observation": observation,
                "template": CUSTOM,
                "template_sha256": template_hash(text),
                "template_path": str(path),
            }
        )

    @classmethod
    def unknown_prompts(cls, observation: str) -> Recipe:
        return cls.model_validate({"prompt_mode": None, "observation": observation})

    def describe(self) -> str:
        """One line for messages: ``prompt mode sft (template sft-text 1a2b3c4d...), observation text``."""
        if self.prompt_mode is None:
            return f"prompts of no built-in template, observation {self.observation}"
        where = self.template_path or self.template
        sha = (self.template_sha256 or "")[:8]
        return f"prompt mode {self.prompt_mode} (template {where} {sha}), observation {self.observation}"

    def conflicts(self, other: Recipe) -> list[str]:
        """The settings in which two recipes disagree (the prompt only where both know it)."""
        out = []
        both = self.prompt_mode is not None and other.prompt_mode is not None
        if both and (self.prompt_mode, self.template_sha256) != (other.prompt_mode, other.template_sha256):
            out.append("prompt")
        if self.observation != other.observation:
            out.append("observation")
        return out


def parse_recipe(value: Any, where: str | Path) -> Recipe:
    """A recorded recipe (a JSON object), checked; anything else is a RecipeError naming ``where``."""
    if not isinstance(value, dict):
        raise RecipeError(f"{where}: 'recipe' is {type(value).__name__}, not an object")
    version = value.get("version")
    if isinstance(version, int) and version > RECIPE_VERSION:
        raise RecipeError(
            f"{where}: recipe version {version} was written by a newer votabench (this one reads version "
            f"{RECIPE_VERSION}); upgrade votabench"
        )
    try:
        return Recipe.model_validate(value)
    except ValidationError as e:
        problems = "; ".join(f"{'.'.join(map(str, x['loc'])) or 'recipe'}: {x['msg']}" for x in e.errors())
        raise RecipeError(f"{where}: a malformed recipe ({problems})") from None


def _read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object file; None when it does not exist; a RecipeError when it cannot be read."""
    try:
        text = path.read_text("utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as e:
        raise RecipeError(f"cannot read {path}: {e}") from None
    try:
        data = json.loads(text)
    except ValueError as e:
        raise RecipeError(f"{path} is not valid JSON ({e}); restore or remove it") from None
    if not isinstance(data, dict):
        raise RecipeError(f"{path} holds {type(data).__name__}, not a JSON object; restore or remove it")
    return data


def read_checkpoint_recipe(checkpoint: str | Path) -> Recipe | None:
    """The recipe a checkpoint was trained with, from its ``votabench.json``; None when it records none.

    The one reader of it (``--policy hf``, ``votabench eval``, the trainer reading its base model).
    Checkpoints from before recipes recorded top-level ``prompt_mode`` / ``observation``: they read as
    the built-in template of that mode in the observation's world (observation ``text`` if unrecorded).
    """
    path = Path(checkpoint) / CHECKPOINT_FILE
    info = _read_json(path)
    if info is None:
        return None
    if "recipe" in info:
        return None if info["recipe"] is None else parse_recipe(info["recipe"], path)
    mode, observation = info.get("prompt_mode"), info.get("observation")
    if observation is not None and observation not in OBSERVATION_MODES:
        raise RecipeError(f"{path}: observation {observation!r} is not one of {', '.join(OBSERVATION_MODES)}")
    if mode is None:
        return None if observation is None else Recipe.unknown_prompts(observation)
    try:
        return Recipe.builtin(str(mode), observation or "text")
    except PromptError as e:
        raise RecipeError(f"{path}: {e}") from None


def collected_recipe(data: str | Path) -> Recipe | None:
    """The recipe the collector recorded for the data folder ``data``; None when its manifest is absent
    or has no recipe (data collected before recipes: the trainer migrates it)."""
    path = Path(data) / COLLECT_MANIFEST
    manifest = _read_json(path)
    if manifest is None or manifest.get("recipe") is None:
        return None
    return parse_recipe(manifest["recipe"], path)


def collected_observation(data: str | Path) -> str | None:
    """The observation mode of the collection in ``data`` (its manifest's search config), or None."""
    manifest = _read_json(Path(data) / COLLECT_MANIFEST)
    config = manifest.get("config") if manifest else None
    observation = config.get("observation") if isinstance(config, dict) else None
    return observation if observation in OBSERVATION_MODES else None
