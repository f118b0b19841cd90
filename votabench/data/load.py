"""Load built episodes and scenes; build them on first use when a source is at hand.

Built files are validated when loaded (every entry against the :mod:`votabench.data.models` types). A
damaged one (truncated, edited, an entry missing a field) is rebuilt once when the upstream files are at
hand (``$VOTABENCH_SOURCE`` or a complete download cache); otherwise loading stops with one line that
names the file and the command to run, instead of failing every episode later.
"""

from __future__ import annotations

import json
import os
import sys
import threading
from collections.abc import Callable, Iterable
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from votabench.data.build import FORMAT_VERSION, ICL_EXAMPLES_FILE, build, verify_sources
from votabench.data.models import LABEL_ORDER, SPLITS, TASK_TYPES, Episode, ExamplePlan, Scene
from votabench.data.paths import built_dir, env_source, upstream_dir
from votabench.data.sources import source_files, sources_digest
from votabench.errors import (
    DataIntegrityError,
    DataNotFoundError,
    OptionError,
    UnknownEpisodeError,
    VotabenchError,
)

if TYPE_CHECKING:
    from pydantic import TypeAdapter

_lock = threading.Lock()
T = TypeVar("T")


class _Damaged(Exception):
    """A built file parses as JSON but does not hold what it should."""


OFFLINE_ENV = "VOTABENCH_OFFLINE"

NO_DATA_HELP = (
    "VoTa-Bench data is not available. Run `votabench data download` (fetches the pinned upstream files, "
    "about 5 MB, into {home}), or `votabench data build --source DIR` with a local copy of them "
    "(or set VOTABENCH_SOURCE=DIR)."
)


def no_data_help() -> str:
    return NO_DATA_HELP.format(home=upstream_dir())


def build_status(out: Path | None = None) -> dict[str, Any] | None:
    """The ``build.json`` of a current build, or None when there is none or it is stale."""
    p = (out or built_dir()) / "build.json"
    try:
        meta = json.loads(p.read_text())
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    if not isinstance(meta, dict) or not is_current(meta):
        return None
    return meta


def is_current(header: dict[str, Any]) -> bool:
    """Whether a built file's header matches this votabench's format and the pinned sources."""
    return header.get("format_version") == FORMAT_VERSION and header.get("sources_digest") == sources_digest()


def downloaded_complete() -> bool:
    """Every pinned file is in the download cache (the downloader only ever names verified files)."""
    up = upstream_dir()
    return all((up / f.path).is_file() for f in source_files())


def _auto_download() -> Path:
    """First use without any data: fetch it, unless ``$VOTABENCH_OFFLINE`` says not to try."""
    if os.environ.get(OFFLINE_ENV, "").lower() not in ("", "0", "false", "no"):
        raise DataNotFoundError(no_data_help() + f" (automatic download skipped: {OFFLINE_ENV} is set)")
    from votabench.data.download import download

    print(
        f"votabench: no VoTa-Bench data yet; downloading the pinned files into {upstream_dir()}",
        file=sys.stderr,
    )
    try:
        download(retries=2, backoff=0.5, timeout=15.0, progress=sys.stderr.isatty())
    except VotabenchError as e:
        raise DataNotFoundError(f"automatic download failed: {e}. " + no_data_help()) from None
    return upstream_dir()


def ensure_built() -> Path:
    """Return the built-data folder, building it from ``$VOTABENCH_SOURCE`` or a download if needed.

    Order: a current build; else ``$VOTABENCH_SOURCE``; else a complete download cache; else an
    automatic download (skipped with ``$VOTABENCH_OFFLINE=1``). Without any of them the error names
    the commands to run.
    """
    out = built_dir()
    if build_status(out) is not None:
        return out
    with _lock:
        if build_status(out) is not None:
            return out
        src = env_source()
        if src is None:
            src = upstream_dir() if downloaded_complete() else _auto_download()
        verify_sources(src)
        build(src, out, verify=False)
        _clear_caches()
    return out


def _sources_at_hand() -> bool:
    return env_source() is not None or downloaded_complete()


def _read_built(name: str, parse: Callable[[dict[str, Any]], T]) -> T:
    """The built file ``name``, parsed and validated by ``parse`` (which raises :class:`_Damaged`)."""
    out = ensure_built()
    p = out / name
    for attempt in (0, 1):
        try:
            data = json.loads(p.read_text())
            if isinstance(data, dict) and is_current(data):
                return parse(data)
            problem = "it is from another build (format version or sources differ)"
        except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError, _Damaged) as e:
            problem = str(e) if isinstance(e, _Damaged) else f"{type(e).__name__}: {e}"
        except RecursionError:
            problem = "it is nested too deeply"
        if attempt == 0 and _sources_at_hand():
            # A built file deleted or damaged behind build.json's back: drop the marker and rebuild once.
            (out / "build.json").unlink(missing_ok=True)
            out = ensure_built()
            continue
        break
    raise DataIntegrityError(
        f"{p}: built file is damaged ({problem}); rebuild it with `votabench data build --force`"
        + ("" if _sources_at_hand() else " (after `votabench data download`, or with --source DIR)")
    )


_ADAPTERS: dict[type, TypeAdapter[Any]] = {}


def _adapter(model: type[T]) -> TypeAdapter[list[T]]:
    """One pydantic adapter per model (building one is slow), kept for the process."""
    adapter = _ADAPTERS.get(model)
    if adapter is None:
        from pydantic import TypeAdapter

        # A runtime class as a type argument: fine for pydantic, not expressible to a type checker.
        adapter = _ADAPTERS[model] = TypeAdapter(list[model])  # type: ignore[valid-type]
    return adapter


def _entries(data: dict[str, Any], key: str, model: type[T]) -> list[T]:
    """``data[key]`` validated as a list of ``model`` (a dataclass of :mod:`votabench.data.models`)."""
    from pydantic import ValidationError

    items = data.get(key)
    if not isinstance(items, list):
        raise _Damaged(f"no {key!r} list")
    try:
        return _adapter(model).validate_python(items)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        more = f" and {e.error_count() - 1} more" if e.error_count() > 1 else ""
        raise _Damaged(f"{key}[{where}]: {err['msg']}{more}") from None


def _parse_episodes(data: dict[str, Any]) -> tuple[Episode, ...]:
    return tuple(_entries(data, "episodes", Episode))


def _parse_scenes(data: dict[str, Any]) -> dict[int, Scene]:
    return {s.number: s for s in _entries(data, "scenes", Scene)}


@cache
def _episodes(split: str) -> tuple[Episode, ...]:
    return _read_built(f"episodes-{split}.json", _parse_episodes)


@cache
def _episode_index(split: str) -> dict[str, Episode]:
    return {e.id: e for e in _episodes(split)}


def _parse_examples(data: dict[str, Any]) -> tuple[ExamplePlan, ...]:
    examples = tuple(_entries(data, "examples", ExamplePlan))
    if not examples:
        raise _Damaged("no ICL examples")
    return examples


@cache
def _scenes() -> dict[int, Scene]:
    return _read_built("scenes.json", _parse_scenes)


@cache
def _icl_examples() -> tuple[ExamplePlan, ...]:
    return _read_built(ICL_EXAMPLES_FILE, _parse_examples)


def _clear_caches() -> None:
    _episodes.cache_clear()
    _episode_index.cache_clear()
    _scenes.cache_clear()
    _icl_examples.cache_clear()


def load_episodes(
    split: str,
    *,
    types: Iterable[str] | None = None,
    scenes: Iterable[int] | None = None,
    ids: Iterable[str] | None = None,
) -> list[Episode]:
    """Episodes of ``split`` (``seen``, ``unseen`` or ``train``) in dec14 order.

    ``types`` filters by type label ("Heat & Place") or ALFRED task type; ``ids`` keeps the given
    order and raises ``UnknownEpisodeError`` for an id not in the split.
    """
    if split not in SPLITS:
        raise OptionError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    wanted = None if types is None else {t.strip().lower() for t in types}
    if wanted is not None:
        known = {lab.lower() for lab in LABEL_ORDER} | set(TASK_TYPES)
        unknown = sorted(t for t in wanted if t not in known)
        if unknown:
            raise OptionError(
                f"unknown task type(s) {', '.join(map(repr, unknown))}; use a label "
                f"({', '.join(LABEL_ORDER)}) or an ALFRED task type ({', '.join(TASK_TYPES)})"
            )
    if ids is not None:
        index = _episode_index(split)
        out = []
        for i in ids:
            if i not in index:
                raise UnknownEpisodeError(f"episode {i!r} is not in split {split!r}")
            out.append(index[i])
    else:
        out = list(_episodes(split))
    if wanted is not None:
        out = [e for e in out if e.type_label.lower() in wanted or e.task_type in wanted]
    if scenes is not None:
        keep = set(scenes)
        out = [e for e in out if e.scene in keep]
    return out


def get_episode(episode_id: str, split: str | None = None) -> Episode:
    """The episode with this id, searched in ``split`` or in every split."""
    for s in [split] if split else SPLITS:
        e = _episode_index(s).get(episode_id)
        if e is not None:
            return e
    raise UnknownEpisodeError(f"episode {episode_id!r} not found" + (f" in split {split!r}" if split else ""))


def load_scene(n: int) -> Scene:
    """The scene ``FloorPlan<n>``."""
    try:
        return _scenes()[int(n)]
    except KeyError:
        raise KeyError(f"no scene FloorPlan{n}; scenes are {sorted(_scenes())[:3]}... ") from None


def all_scenes() -> dict[int, Scene]:
    return dict(_scenes())


def load_icl_examples() -> tuple[ExamplePlan, ...]:
    """The ICL prompt's worked example plans, built with the episodes (:mod:`votabench.data.examples`)."""
    return _icl_examples()
