"""One generic registry with lazy ``module:object`` entries and entry-point groups.

Built-ins register by import path, plugins by entry points, users by ``--policy module:Class``; nothing
is imported until it is asked for, so ``import votabench`` stays light.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Iterable
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any, Generic, TypeVar, cast

from votabench.errors import OptionError, VotabenchError

if TYPE_CHECKING:  # types only: importing them here would load the backends and policies at import
    from votabench.backends.base import Backend
    from votabench.policies.base import Judge, Policy

T = TypeVar("T")


class RegistryError(VotabenchError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def load_object(spec: str) -> object:
    """Import ``package.module:attr`` (``attr`` may be dotted)."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise RegistryError(f"{spec!r} is not of the form 'module:object'")
    try:
        obj: object = importlib.import_module(module_name)
    except ImportError as e:
        raise RegistryError(f"cannot import {module_name!r} for {spec!r}: {e}") from e
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise RegistryError(f"{module_name!r} has no attribute {attr!r}") from None
    return obj


def _parameters(factory: Callable[..., object]) -> list[inspect.Parameter] | None:
    try:
        return list(inspect.signature(factory).parameters.values())
    except (TypeError, ValueError):  # a builtin or C callable: nothing to check against
        return None


def _option_names(factory: Callable[..., object]) -> list[str]:
    """The keyword options a factory names (``self`` and ``*args``/``**kwargs`` left out)."""
    params = _parameters(factory) or []
    return [
        p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self"
    ]


def _unknown_options(factory: Callable[..., object], options: Iterable[str]) -> list[str]:
    params = _parameters(factory)
    if params is None or any(p.kind is p.VAR_KEYWORD for p in params):
        return []
    known = set(_option_names(factory))
    return [o for o in options if o not in known]


class Registry(Generic[T]):
    """Named factories of one kind (policies, judges, backends, ...); ``T`` is what a factory returns."""

    def __init__(self, kind: str, group: str | None = None) -> None:
        self.kind = kind
        self.group = group  # entry-point group, e.g. "votabench.policies"
        self._specs: dict[str, str] = {}
        self._loaded: dict[str, Callable[..., T]] = {}
        self._requires: dict[str, tuple[tuple[str, ...], str | None]] = {}
        self._scanned = False

    def register(
        self,
        name: str,
        target: str | Callable[..., T],
        *,
        requires: tuple[str, ...] = (),
        extra: str | None = None,
    ) -> None:
        """Register ``target``: a ``module:object`` string (lazy) or the object itself.

        ``requires`` names the third-party modules the target needs beyond its own module (installed by
        the optional ``extra``), so that ``votabench list`` can tell without importing anything.
        """
        if requires:
            self._requires[name] = (tuple(requires), extra)
        if isinstance(target, str):
            self._specs[name] = target
            self._loaded.pop(name, None)
        else:
            self._loaded[name] = target

    def _scan(self) -> None:
        if self._scanned or self.group is None:
            return
        self._scanned = True
        for ep in entry_points(group=self.group):
            self._specs.setdefault(ep.name, ep.value)

    def names(self) -> list[str]:
        self._scan()
        return sorted(set(self._specs) | set(self._loaded))

    def spec(self, name: str) -> str | None:
        """The ``module:object`` target of ``name``, not imported (None for objects registered directly)."""
        self._scan()
        return self._specs.get(name)

    def requires(self, name: str) -> tuple[tuple[str, ...], str | None]:
        """The modules ``name`` needs besides its target's own, and the extra that installs them."""
        return self._requires.get(name, ((), None))

    def get(self, name: str) -> Callable[..., T]:
        """The factory for ``name``; ``module:Class`` works for classes not registered anywhere."""
        if name in self._loaded:
            return self._loaded[name]
        self._scan()
        spec = self._specs.get(name)
        if spec is None:
            if ":" in name:
                spec = name
            else:
                raise RegistryError(
                    f"unknown {self.kind} {name!r}; available: {', '.join(self.names()) or '(none)'}; "
                    f"or give 'module:Class'"
                )
        obj = load_object(spec)
        if not callable(obj):
            raise RegistryError(f"{self.kind} {name!r} ({spec}) is not callable")
        # The one unchecked step: a string target is trusted to build a T (nothing can check it statically).
        factory = cast("Callable[..., T]", obj)
        self._loaded[name] = factory
        return factory

    def accepts(self, name: str, option: str) -> bool:
        """Whether ``name``'s factory takes the keyword option ``option`` (a ``**kwargs`` takes any)."""
        return not _unknown_options(self.get(name), (option,))

    def check_options(self, name: str, options: dict[str, object]) -> None:
        """Raise a clear error when ``name``'s factory does not take these keyword options.

        Lets a command reject a mistyped ``--policy-arg`` before any episode runs (or any worker starts).
        The one option rule of the project (the runner's check is this one): an option is known when the
        factory has a keyword parameter of that name or a ``**kwargs``; a factory without a readable
        signature takes anything. A missing required option is the factory's own error, at creation.
        """
        factory = self.get(name)
        unknown = _unknown_options(factory, options)
        if unknown:
            raise RegistryError(
                f"{self.kind} {name!r} does not take option(s) {', '.join(unknown)}; "
                f"it takes: {', '.join(_option_names(factory)) or 'none'}"
            )

    def create(self, name: str, **kwargs: object) -> T:
        self.check_options(name, kwargs)
        try:
            return self.get(name)(**kwargs)
        except VotabenchError:
            raise
        except ValueError as e:  # a bad option value (noise="abc"): the message says which
            raise OptionError(str(e)) from e
        except TypeError as e:  # e.g. a wrong type deep in the factory: name the factory
            raise OptionError(f"cannot create {self.kind} {name!r}: {e}") from e


policies: Registry[Policy] = Registry("policy", "votabench.policies")
judges: Registry[Judge] = Registry("judge", "votabench.judges")
backends: Registry[Backend] = Registry("backend", "votabench.backends")
# Collectors and trainers live in plugins only (the core never calls one), so their results are
# the plugins' own types: callers narrow them (e.g. to votabench_treesearch's TreeSearchCollector).
collectors: Registry[Any] = Registry("collector", "votabench.collectors")
trainers: Registry[Any] = Registry("trainer", "votabench.trainers")

# The core's own backend; others (``ai2thor`` from the ``[thor]`` plugin) come from the entry points.
backends.register("symbolic", "votabench.backends.symbolic:SymbolicBackend")
policies.register("expert", "votabench.policies.builtin:ExpertPolicy")
policies.register("replay", "votabench.policies.builtin:ReplayPolicy")
policies.register("random", "votabench.policies.builtin:RandomPolicy")
policies.register("scripted", "votabench.policies.builtin:ScriptedPolicy")
