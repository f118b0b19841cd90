"""What a policy answered, as PolicyOutputs: the one rule for wrong types (issue 12.1).

A policy's bug (a step that is not text, a raw answer that is not text, an element that is neither a
PolicyOutput nor a string) becomes an invalid output of that lane with an error that says what was wrong;
only a wrong container or count is the whole batch's failure (ValueError), since no lane can be told
its answer then. Coerced before anything is executed: a record that failed to build after the backend
stepped would leave the backend one step ahead of the session.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from votabench.policies.base import PolicyOutput


def as_output(action: Any, expected: str = "a PolicyOutput") -> PolicyOutput:
    """One lane's answer as a well-typed PolicyOutput (never raises). ``expected`` names what the caller
    takes, for the error of an answer of another type (the env's ``step`` takes "a step text")."""
    if isinstance(action, PolicyOutput):
        meta = action.meta if isinstance(action.meta, dict) else {}
        error = action.error if action.error is None or isinstance(action.error, str) else repr(action.error)
        if not isinstance(action.step, str):
            wrong = f"step is {type(action.step).__name__}, not str"
            return PolicyOutput(step="", raw=_text_or_none(action.raw), meta=meta, error=wrong)
        if action.raw is not None and not isinstance(action.raw, str):  # the policy's bug, not the env's
            wrong = f"policy output's raw is {type(action.raw).__name__}, not str"
            return PolicyOutput(step="", meta=meta, error=error or wrong)
        return PolicyOutput(step=action.step, raw=action.raw, meta=meta, error=error, infra=action.infra)
    if isinstance(action, str):
        return PolicyOutput(step=action)
    return PolicyOutput(step="", error=f"policy returned {type(action).__name__}, not {expected}")


def coerce_outputs(result: Any, n: int) -> list[PolicyOutput]:
    """The policy's answer to ``n`` inputs as ``n`` PolicyOutputs. A wrong container or count is a policy
    bug (raises ValueError); a bad element becomes an invalid output of that lane."""
    if isinstance(result, (str, bytes)) or not isinstance(result, Sequence):
        raise ValueError(f"policy.act returned {type(result).__name__}, not a list of outputs")
    if len(result) != n:
        raise ValueError(f"policy.act returned {len(result)} outputs for {n} inputs")
    return [as_output(r) for r in result]


def _text_or_none(raw: Any) -> str | None:
    return raw if isinstance(raw, str) else None
