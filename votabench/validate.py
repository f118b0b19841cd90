"""Option and file validation with pydantic models, reported as one line that names the option.

A small ``BaseModel`` declares the options' types and bounds; :func:`validated` builds it and turns a
``ValidationError`` into the caller's error class with one message, in the project's wording
(``concurrency must be at least 1``, ``timeout must be a number, got 'abc'``). Validators of a model
raise ``ValueError`` with the whole message; it is passed on as written.
"""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)

_KINDS = {"int": "an integer", "float": "a number", "bool": "true or false", "string": "a string"}


def validated(model: type[M], error: type[Exception], prefix: str = "", /, **values: Any) -> M:
    """``model(**values)``, or ``error(prefix + one line)`` naming the first bad value."""
    try:
        return model(**values)
    except ValidationError as e:
        raise error(prefix + one_line(e)) from None


def one_line(e: ValidationError) -> str:
    err = e.errors(include_url=False)[0]
    name = ".".join(str(p) for p in err["loc"]) or "value"
    kind, ctx, got = err["type"], err.get("ctx") or {}, err.get("input")
    if kind == "value_error":  # our own validators' message, whole
        return str(ctx.get("error", err["msg"]))
    if kind == "missing":
        return f"{name} is required"
    if kind == "extra_forbidden":
        return f"unknown field {name}"
    if kind == "greater_than_equal":
        return f"{name} must be at least {ctx['ge']}, got {got!r}"
    if kind == "greater_than":
        return f"{name} must be > {ctx['gt']}, got {got!r}"
    if kind == "less_than_equal":
        return f"{name} must be at most {ctx['le']}, got {got!r}"
    if kind == "literal_error":
        return f"{name} must be {ctx['expected']}, got {got!r}"
    base = kind.split("_")[0]
    if base in _KINDS:
        return f"{name} must be {_KINDS[base]}, got {got!r}"
    return f"{name}: {err['msg']}"
