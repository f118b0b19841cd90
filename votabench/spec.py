"""Options declared once: a dataclass field carries its default, its help and how a command shows it.

A stage's spec (``RunConfig`` for ``eval``, the collector's ``CollectConfig``) is a dataclass whose fields
are declared with :func:`option`. The command-line options are generated from
those fields (:mod:`votabench.cli.spec`), the manifest records the spec, and a resume compares the fields
marked ``compared`` (:func:`not_compared` lists the others). This module imports nothing of votabench and
nothing heavy, so configs and plugins can use it without loading a CLI.

``metadata["help"]`` is the help text; the rest of what the CLI needs is one :class:`Cli` under
``metadata["cli"]``, absent for a field that is no option. (The trainer's options keep ``help`` alone in
their metadata, since ``HfArgumentParser`` hands every entry to argparse; :func:`help_of` reads them too.)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field
from typing import Any


class _Unset:
    def __repr__(self) -> str:
        return "UNSET"


UNSET: Any = _Unset()  # Cli.default when the option's default is the field's


@dataclass(frozen=True)
class Cli:
    """How a spec field appears on the command line (its help is the field's ``metadata["help"]``).

    ``default``: the option's default where it differs from the field's, e.g. ``None`` for "not given:
    decided later" (the field's own default still applies when the value is resolved); ``UNSET``: the
    field's default. ``type``: the option's type where it differs from the field's annotation.
    """

    flags: tuple[str, ...] = ()  # the option's names; () is --field-name
    min: float | None = None
    hidden: bool = False
    default: Any = UNSET
    type: Any = None
    show_default: bool | None = None


_AN_OPTION = Cli()  # the usual case: --field-name, the field's default


def option(
    default: Any = MISSING,
    help: str = "",
    *,
    factory: Callable[[], Any] | None = None,
    cli: Cli | None = _AN_OPTION,
    compared: bool = True,
) -> Any:
    """A dataclass field with its help text; ``cli=None`` keeps it off the command line, ``compared=False``
    lets a resumed run change it (it does not change what the run computes)."""
    metadata: dict[str, Any] = {"help": help, "compared": compared}
    if cli is not None:
        metadata["cli"] = cli
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


def same_as(cls: type, name: str, **changes: Any) -> Any:
    """A new field declared like ``cls.name`` (its default, help and CLI form), for a spec that holds the
    same option as another one (``RunConfig`` and the executor options); ``changes`` replace metadata
    entries (``compared=False``)."""
    f = _field(cls, name)
    metadata = {**f.metadata, **changes}
    if f.default_factory is not MISSING:
        return field(default_factory=f.default_factory, metadata=metadata)
    return field(default=f.default, metadata=metadata)


def _field(cls: type, name: str) -> dataclasses.Field[Any]:
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f
    raise KeyError(f"{cls.__name__} has no option {name!r}")


def help_of(cls: type, name: str) -> str:
    """The help text of option ``name`` of the spec ``cls``."""
    return str(_field(cls, name).metadata.get("help", ""))


def cli_of(f: dataclasses.Field[Any]) -> Cli | None:
    """How field ``f`` appears on the command line; None when it is no option."""
    cli = f.metadata.get("cli")
    return cli if isinstance(cli, Cli) else None


def default_of(f: dataclasses.Field[Any]) -> Any:
    """The field's default (a fresh one for a factory); ``MISSING`` when it is required."""
    if f.default_factory is not MISSING:
        return f.default_factory()
    return f.default


def not_compared(cls: type) -> frozenset[str]:
    """The fields of ``cls`` that a resumed run may change."""
    return frozenset(f.name for f in dataclasses.fields(cls) if f.metadata.get("compared", True) is False)


def values_of(cls: type, values: dict[str, Any]) -> dict[str, Any]:
    """The entries of ``values`` that are fields of ``cls`` (what a command collected, for one spec)."""
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in values.items() if k in names}
