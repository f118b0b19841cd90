"""What a policy's (or judge's) model is, for a run's manifest: where its weights came from, which chat
template it uses.

A policy or judge factory may offer ``provenance(options) -> dict`` (the ``hf`` policy and judge: the
checkpoint folder, the sha256 of its chat template and, for a model converted from a GGUF file, that
file's sha256). The runner writes the policy's to ``manifest.json`` as ``model_provenance`` and refuses
to resume a run whose model has changed since; the collector records its policy's and judge's
(``model_provenance``, ``judge_model_provenance``). A factory without the hook records nothing (the key
is absent). Nothing heavy is imported here.
"""

from __future__ import annotations

from typing import Any

from votabench.errors import VotabenchError

KEY = "model_provenance"
JUDGE_KEY = "judge_model_provenance"


def policy_provenance(policy: str, options: dict[str, Any]) -> dict[str, Any]:
    """``policy``'s ``provenance(options)``, or {} when it has none or cannot tell (a model that does not
    load fails right after, when the policy is built, with its own message)."""
    from votabench.registry import policies

    return _provenance(policies, policy, options)


def judge_provenance(judge: str, options: dict[str, Any]) -> dict[str, Any]:
    """``judge``'s ``provenance(options)``, or {} (as :func:`policy_provenance`)."""
    from votabench.registry import judges

    return _provenance(judges, judge, options)


def _provenance(registry: Any, name: str, options: dict[str, Any]) -> dict[str, Any]:
    try:
        hook = getattr(registry.get(name), "provenance", None)
    except VotabenchError:  # an unknown name fails later, with the caller's own message
        return {}
    if not callable(hook):
        return {}
    try:
        found = hook(dict(options))
    except Exception:
        return {}
    return dict(found) if isinstance(found, dict) else {}
