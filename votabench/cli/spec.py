"""Typer commands generated from specs: each spec field declared with :func:`votabench.spec.option` is
one command-line option, with the field's name, default and help (see :class:`votabench.spec.Cli` for what
a field may change: other flag names, a minimum, hidden, a CLI-only default).

``command(body, SpecA, SpecB)`` is a typer command whose options are the fields of the specs, in order;
``body(**values)`` gets every option's value by field name.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import types
import typing
from collections.abc import Callable
from dataclasses import MISSING
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import typer

from votabench.spec import UNSET, Cli, cli_of, default_of


def _cli_type(hint: Any) -> Any:
    """The option's type for a field's annotation: a ``Literal`` of strings is a ``str`` (the spec checks
    the value, in its own words), in an optional too."""
    if get_origin(hint) is Literal:
        return str
    args = get_args(hint)
    if get_origin(hint) in (Union, types.UnionType) and args:
        kept = tuple(_cli_type(a) for a in args)
        return Union[kept] if len(kept) > 1 else kept[0]  # noqa: UP007 - built from a tuple at runtime
    return hint


def _optional(hint: Any) -> bool:
    return type(None) in get_args(hint)


def parameter(f: dataclasses.Field[Any], hint: Any, cli: Cli) -> inspect.Parameter:
    """The typer parameter of spec field ``f`` (annotation ``hint``)."""
    default = default_of(f) if cli.default is UNSET else cli.default
    kind = _cli_type(cli.type if cli.type is not None else hint)
    if default is None and not _optional(kind):
        kind = Union[kind, None]  # noqa: UP007 - a runtime type
    info: dict[str, Any] = {"help": f.metadata.get("help") or None, "hidden": cli.hidden}
    if cli.min is not None:
        info["min"] = cli.min
    if cli.show_default is not None:
        info["show_default"] = cli.show_default
    annotation = Annotated[kind, typer.Option(*cli.flags, **info)]  # type: ignore[valid-type]  # built at runtime
    return inspect.Parameter(
        f.name,
        inspect.Parameter.KEYWORD_ONLY,
        default=inspect.Parameter.empty if default is MISSING else default,
        annotation=annotation,
    )


def parameters(spec: type, *, exclude: tuple[str, ...] = ()) -> list[inspect.Parameter]:
    """The command-line options of ``spec``'s fields (those with a :class:`Cli`), in field order."""
    hints = typing.get_type_hints(spec)
    out = []
    for f in dataclasses.fields(spec):
        cli = cli_of(f)
        if cli is not None and f.name not in exclude:
            out.append(parameter(f, hints[f.name], cli))
    return out


def command(body: Callable[..., None], *sources: type | list[inspect.Parameter]) -> Callable[..., None]:
    """A typer command running ``body(**values)``, its options the fields of each spec class (or the
    parameters given) in ``sources``, in order; its help is ``body``'s docstring."""
    params = [p for s in sources for p in (parameters(s) if isinstance(s, type) else s)]
    names = [p.name for p in params]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise TypeError(f"options declared twice for {body.__name__}: {', '.join(twice)}")

    @functools.wraps(body)
    def cmd(**values: Any) -> None:
        body(**values)

    cmd.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    cmd.__annotations__ = {}
    del cmd.__wrapped__  # typer reads the signature above, not body's
    return cmd
