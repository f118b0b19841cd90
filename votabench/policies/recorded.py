"""Run settings that a policy's model records about its training, used where the user set nothing.

A checkpoint trained by ``votabench train`` records the prompt mode and observation mode of its data;
evaluating it with another prompt silently lowers its score. A policy factory may offer
``recorded_defaults(options) -> {"prompt_mode": ..., "observation": ...}`` (the ``hf`` policy reads the
checkpoint's ``votabench.json``); explicit options always win. Nothing heavy is imported here.
"""

from __future__ import annotations

from typing import Any

from votabench.errors import VotabenchError
from votabench.vocab import DEFAULT_OBSERVATION

KEYS = ("prompt_mode", "observation")


def recorded_defaults(policy: str, options: dict[str, Any]) -> dict[str, str]:
    """What ``policy``'s model records (``prompt_mode``, ``observation``), or {} when it records nothing."""
    from votabench.registry import policies

    try:
        hook = getattr(policies.get(policy), "recorded_defaults", None)
    except VotabenchError:  # an unknown policy fails later, with the runner's own message
        return {}
    if not callable(hook):
        return {}
    try:
        found = hook(dict(options)) or {}
    except Exception:  # a defaults hook must never be what stops a run
        return {}
    return {k: v for k, v in dict(found).items() if k in KEYS and isinstance(v, str) and v}


def apply_recorded_defaults(
    policy: str, options: dict[str, Any], observation: str | None
) -> tuple[dict[str, Any], str]:
    """``options`` with the recorded ``prompt_mode`` filled in when not given, and the observation mode:
    the explicit one, else the recorded one, else ``text``. The result is what the manifest records."""
    found = recorded_defaults(policy, options)
    out = dict(options)
    if "prompt_mode" in found and out.get("prompt_mode") is None:
        out["prompt_mode"] = found["prompt_mode"]
    return out, observation or found.get("observation") or DEFAULT_OBSERVATION
