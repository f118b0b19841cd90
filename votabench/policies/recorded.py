"""The recipe a policy's model was trained with (:mod:`votabench.policies.recipe`), used where the user set
nothing.

A checkpoint trained by ``votabench train`` records the prompt mode and observation mode of its data;
evaluating it with another prompt silently lowers its score. A policy factory may offer
``recorded_recipe(options) -> Recipe | None`` (the ``hf`` policy reads the checkpoint's
``votabench.json``); explicit options always win. A factory may also offer
``resolved_config(options) -> dict`` (:func:`resolved_config`). Nothing heavy is imported here.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from votabench.errors import VotabenchError
from votabench.policies.recipe import Recipe
from votabench.vocab import DEFAULT_OBSERVATION


def recorded_recipe(policy: str, options: dict[str, Any]) -> Recipe | None:
    """The recipe ``policy``'s model records, or None when it records none. A recipe that cannot be read
    raises its error (it names the file); a hook that fails otherwise counts as recording nothing."""
    from votabench.registry import policies

    try:
        hook = getattr(policies.get(policy), "recorded_recipe", None)
    except VotabenchError:  # an unknown policy fails later, with the runner's own message
        return None
    if not callable(hook):
        return None
    try:
        found = hook(dict(options))
    except VotabenchError:
        raise
    except Exception:  # a broken hook of a third-party policy must not be what stops a run
        return None
    return found if isinstance(found, Recipe) else None


def resolved_config(policy: str, options: dict[str, Any]) -> dict[str, Any] | None:
    """What ``policy`` resolves at start beyond ``options`` (the model a server serves, the identity of a
    URL read from the environment): its factory's ``resolved_config(options)`` hook, recorded in a run's
    manifest and compared on resume. None when it offers none; its errors are raised (they say why the
    policy cannot start)."""
    from votabench.registry import policies

    try:
        hook = getattr(policies.get(policy), "resolved_config", None)
    except VotabenchError:  # an unknown policy fails later, with the runner's own message
        return None
    if not callable(hook):
        return None
    found = hook(dict(options))
    return dict(found) if isinstance(found, dict) else None


class Applied(NamedTuple):
    """Options as a run records them: ``prompt_mode`` filled from the recipe, the observation mode, and
    notes on explicit options that differ from what the model was trained with."""

    options: dict[str, Any]
    observation: str
    notes: list[str]


def apply_recorded_defaults(policy: str, options: dict[str, Any], observation: str | None) -> Applied:
    """``options`` with the recorded ``prompt_mode`` where none is given, and the observation mode: the
    explicit one, else the recorded one, else ``text``."""
    found = recorded_recipe(policy, options)
    out = _with_recorded_mode(options, found)
    notes: list[str] = []
    if found is not None:
        trained = f"the model was trained with {found.describe()}"
        given_mode = options.get("prompt_mode")
        if given_mode is not None and found.prompt_mode not in (None, str(given_mode).strip().lower()):
            notes.append(f"{trained}; this run uses --prompt-mode {given_mode} as asked")
        if observation is None:
            observation = found.observation
        elif observation != found.observation:
            notes.append(f"{trained}; this run uses --observation {observation} as asked")
    return Applied(out, observation or DEFAULT_OBSERVATION, notes)


def run_settings(
    policy: str, options: dict[str, Any], observation: str
) -> tuple[dict[str, Any], Recipe | None]:
    """What a run's manifest records: ``options`` with the prompt mode of the policy's recorded recipe
    where none is given (the mode the policy then uses, as ``votabench eval`` fills it in), and the
    recipe the run uses (:func:`run_recipe`)."""
    out = _with_recorded_mode(options, recorded_recipe(policy, options))
    return out, _recipe(out, observation)


def _with_recorded_mode(options: dict[str, Any], found: Recipe | None) -> dict[str, Any]:
    out = dict(options)
    if out.get("prompt_mode") is None and found is not None and found.prompt_mode is not None:
        out["prompt_mode"] = found.prompt_mode
    return out


def run_recipe(policy: str, options: dict[str, Any], observation: str) -> Recipe | None:
    """The recipe a run uses: the prompt mode (and ``template``) of ``options``, else the mode the
    policy's model records, in ``observation``'s world. None when neither names a mode (a policy without
    prompts, or one left at its own default) or when they are unusable (the policy then reports that
    itself when it is built)."""
    return run_settings(policy, options, observation)[1]


def _recipe(options: dict[str, Any], observation: str) -> Recipe | None:
    mode = options.get("prompt_mode")
    if mode is None:
        return None
    template = options.get("template")
    try:
        if template is not None:
            return Recipe.custom(str(mode), observation, str(template))
        return Recipe.builtin(str(mode), observation)
    except (VotabenchError, ValueError):
        return None
