"""What a policy's model is, for a run's manifest: where its weights came from, which chat template it uses.

A policy factory may offer ``provenance(options) -> dict`` (the ``hf`` policy: the checkpoint folder,
the sha256 of its chat template and, for a model converted from a GGUF file, that file's sha256). The
runner writes the result to ``manifest.json`` as ``model_provenance`` and refuses to resume a run whose
model has changed since. A policy without the hook records nothing (the key is absent). Nothing heavy is
imported here.
"""

from __future__ import annotations

from typing import Any

from votabench.errors import VotabenchError

KEY = "model_provenance"


def policy_provenance(policy: str, options: dict[str, Any]) -> dict[str, Any]:
    """``policy``'s ``provenance(options)``, or {} when it has none or cannot tell (a model that does not
    load fails right after, when the policy is built, with its own message)."""
    from votabench.registry import policies

    try:
        hook = getattr(policies.get(policy), "provenance", None)
    except VotabenchError:  # an unknown policy fails later, with the runner's own message
        return {}
    if not callable(hook):
        return {}
    try:
        found = hook(dict(options))
    except Exception:
        return {}
    return dict(found) if isinstance(found, dict) else {}
