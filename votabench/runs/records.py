"""Versioned run records: what a run directory holds, as pydantic models with an exported JSON Schema.

A run directory is ``manifest.json`` (a :class:`RunManifest`, the eval stage's :class:`Manifest`),
``episodes.jsonl`` (one :class:`EpisodeRecord` per finished episode) and ``summary.json`` (a
:class:`RunSummary`, computed by :mod:`votabench.scoring.metrics`).
Metrics, reports, the leaderboard, the collector and the trainer all read these models, so a change of
meaning bumps :data:`SCHEMA_VERSION`.

Records are serializable by construction: every free-form value a policy or a backend hands over (the
raw response, ``policy_meta``, messages, errors, extra fields) passes :func:`json_safe` when a record is
built, so one odd value (a numpy scalar, a lone surrogate, a structure nested 300 deep) cannot stop a
run from writing it.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import json
import math
import subprocess
from collections.abc import Collection, Mapping, Sequence
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any, ClassVar, Generic, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator

from votabench.policies.recipe import Recipe
from votabench.runs.runspec import RunConfig
from votabench.spec import not_compared

# 2: EpisodeRecord.error_kind (absent in version-1 records, which read as before).
SCHEMA_VERSION = 2

# -------------------------------------------------------------------------------------------------
# Making any value JSON-safe

MAX_DEPTH = 32  # nesting levels kept; deeper values become a marker string
MAX_STR = 100_000  # characters of one string
MAX_ITEMS = 10_000  # items of one list or mapping
MAX_CHARS = 2_000_000  # characters of all strings of one value (a step's meta, a raw response, ...)
MAX_NODES = 200_000  # values visited in one value (guards fan-out and shared references)


class _Budget:
    __slots__ = ("chars", "nodes")

    def __init__(self) -> None:
        self.chars, self.nodes = MAX_CHARS, MAX_NODES


def _safe_str(s: str, budget: _Budget) -> str:
    if not s.isascii():
        try:
            s.encode("utf-8")
        except UnicodeEncodeError:  # lone surrogates (from bad bytes or JSON "\ud800"): U+FFFD each
            s = s.encode("utf-16", "surrogatepass").decode("utf-16", "replace")
    limit = min(MAX_STR, max(budget.chars, 0))
    if len(s) > limit:
        s = s[:limit] + f"...[truncated {len(s) - limit} characters]"
    budget.chars -= len(s)
    return s


def _key(k: Any, budget: _Budget) -> str:
    if isinstance(k, str):
        return _safe_str(k, budget)
    if isinstance(k, int) and not isinstance(k, bool) and k.bit_length() > 64:
        return f"<int of {k.bit_length()} bits>"
    if k is None or isinstance(k, (bool, int, float)):
        return json.dumps(k)
    return _safe_str(_other(k), budget)


def _other(v: Any) -> str:
    try:
        text = str(v)
    except Exception:
        text = ""
    return text[:200] or f"<{type(v).__name__}>"


def _safe(v: Any, depth: int, budget: _Budget, path: set[int]) -> Any:
    budget.nodes -= 1
    if budget.nodes < 0 or budget.chars < 0:
        return "<truncated: value size limit>"
    if v is None or isinstance(v, bool):
        return v
    if isinstance(v, int):
        return int(v) if v.bit_length() <= 256 else f"<int of {v.bit_length()} bits>"
    if isinstance(v, float):
        return float(v) if math.isfinite(v) else None  # JSON has no NaN or Infinity
    if isinstance(v, str):
        return _safe_str(str(v), budget)
    if isinstance(v, (bytes, bytearray, memoryview)):
        return _safe_str(bytes(v[:MAX_STR]).decode("utf-8", "replace"), budget)
    if isinstance(v, enum.Enum):
        return _safe(v.value, depth, budget, path)
    if hasattr(v, "dtype") and callable(getattr(v, "tolist", None)):  # numpy scalars and arrays
        size = getattr(v, "size", 1)
        if isinstance(size, int) and size > MAX_ITEMS:
            return f"<array of shape {getattr(v, 'shape', '?')} and dtype {v.dtype}>"
        try:
            return _safe(v.tolist(), depth, budget, path)
        except Exception:
            return _other(v)
    if isinstance(v, BaseModel):
        v = v.model_dump()
    elif dataclasses.is_dataclass(v) and not isinstance(v, type):
        v = {f.name: getattr(v, f.name, None) for f in dataclasses.fields(v)}
    if isinstance(v, (Mapping, list, tuple, set, frozenset)):
        if depth >= MAX_DEPTH:
            return f"<truncated: nested deeper than {MAX_DEPTH} levels>"
        if id(v) in path:
            return "<cycle>"
        path.add(id(v))
        try:
            if isinstance(v, Mapping):
                out: dict[str, Any] = {}
                for i, (k, x) in enumerate(v.items()):
                    if i >= MAX_ITEMS:
                        out["<truncated>"] = f"{len(v) - MAX_ITEMS} more items"
                        break
                    out[_key(k, budget)] = _safe(x, depth + 1, budget, path)
                return out
            items = list(v) if isinstance(v, (set, frozenset)) else v
            kept = [_safe(x, depth + 1, budget, path) for x in items[:MAX_ITEMS]]
            if len(items) > MAX_ITEMS:
                kept.append(f"<truncated: {len(items) - MAX_ITEMS} more items>")
            return kept
        finally:
            path.discard(id(v))
    return _safe_str(_other(v), budget)


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON data: numpy scalars and arrays become numbers and lists, lone surrogates
    become U+FFFD, NaN and infinities None, other objects their text; nesting below :data:`MAX_DEPTH`,
    long strings, long containers and oversized values are cut, with a marker saying so."""
    return _safe(value, 0, _Budget(), set())


def safe_text(value: Any) -> str | None:
    """A free-form text field: None stays None, any other value becomes JSON-safe text."""
    if value is None or isinstance(value, str):
        kept: str | None = json_safe(value)  # None stays None, a string stays a (maybe cut) string
        return kept
    safe = json_safe(value)
    return safe if isinstance(safe, str) else json.dumps(safe, ensure_ascii=False)


def _plain(v: Any) -> bool:
    """Already JSON-safe and small (the common case, checked without building anything)."""
    t = type(v)
    if v is None or t is bool or t is int:
        return t is not int or -(2**63) <= v < 2**63
    if t is float:
        return math.isfinite(v)
    if t is str:
        return len(v) <= MAX_STR and (v.isascii() or _encodes(v))
    return False


def _encodes(s: str) -> bool:
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _plain_tree(v: Any, depth: int, budget: _Budget) -> bool:
    """Whether :func:`json_safe` would return ``v`` unchanged: plain values, dicts with string keys and
    lists, within every limit it applies (checked without building anything; a step's metadata is such a
    tree, and rebuilding it cost more than the rest of the step)."""
    budget.nodes -= 1
    t = type(v)
    if budget.nodes < 0:
        return False
    if t is str:
        if len(v) > min(MAX_STR, budget.chars) or not (v.isascii() or _encodes(v)):
            return False
        budget.chars -= len(v)
        return True
    if t is dict or t is list:
        if depth >= MAX_DEPTH or len(v) > MAX_ITEMS:
            return False
        if t is list:
            return all(_plain_tree(x, depth + 1, budget) for x in v)
        return all(
            type(k) is str and _plain_tree(k, depth, budget) and _plain_tree(x, depth + 1, budget)
            for k, x in v.items()
        )
    return _plain(v)


def _plain_value(v: Any) -> bool:
    return _plain_tree(v, 0, _Budget())


def _sanitize_fields(
    data: Any, model: type[BaseModel], texts: tuple[str, ...], values: tuple[str, ...]
) -> Any:
    if not isinstance(data, dict):
        return data
    changes: dict[str, Any] = {}
    for k in texts:
        v = data.get(k)
        if v is not None and not (type(v) is str and _plain(v)):
            changes[k] = safe_text(v)
    for k in values:
        if k in data and not _plain_value(data[k]):
            changes[k] = json_safe(data[k])
    fields = model.model_fields
    for k, v in data.items():  # extra="allow": what else a producer attached
        if k not in fields and not _plain_value(v):
            changes[k] = json_safe(v)
    return {**data, **changes} if changes else data


# The most planner outputs (or plan steps) a record may count: far above any episode (the loop stops at 25
# outputs, the longest upstream plan is far shorter), far below where a count stops being a number.
MAX_COUNT = 10_000

# Why an episode ended. "done": the planner said done; "step_limit": 25 planner outputs;
# "first_step_invalid": the first output was invalid (the reference drops such episodes, we count them
# as failures); "error": the policy or the backend raised; "timeout": a policy call or the episode ran
# past its time limit; "parser_crash": the reference's parser raised on an answer (`Action: []`) and,
# under rules empty_brackets="drop", the episode ended there as the reference ends it.
EndReason = Literal[
    "done", "step_limit", "first_step_invalid", "error", "timeout", "interrupted", "parser_crash"
]
StepKind = Literal["executed", "done", "invalid"]
# Who failed, for an episode that ended on an error or a timeout. "policy" and "backend": the policy's or
# the simulator's own failure, kept as the episode's result. "infra": the infrastructure failed (network,
# a server's 5xx after retries, a dead worker process); not the model's result, so ``--resume`` runs the
# episode again. "record": the episode's record could not be written as it was; a stub stands for it.
ErrorKind = Literal["policy", "backend", "infra", "record"]


class StepRecord(BaseModel):
    """One planner output of an episode and what became of it."""

    model_config = ConfigDict(extra="allow")

    index: int = Field(description="0-based index of the planner output in the episode")
    step: str = Field(description="the skill text the session acted on ('' for an unusable output)")
    raw: str | None = Field(default=None, description="the policy's raw response, when it had one")
    kind: StepKind = Field(description="executed by the backend, a 'done' (never executed), or invalid")
    success: bool = Field(description="the step executed successfully")
    message: str = Field(default="", description="the skill's message ('' on success)")
    feedback: str = Field(default="", description="the feedback string the next prompt shows")
    counted: bool = Field(description="counts toward L (an executed or attempted non-done step)")
    category: str | None = Field(
        default=None,
        description="the backend's outcome category (ok, dependency, affordance, ...), when it gives one",
    )
    reason: str | None = Field(default=None, description="the backend's reason for a failure, in words")
    policy_meta: dict[str, Any] = Field(default_factory=dict)
    policy_error: str | None = None
    policy_s: float | None = Field(default=None, description="wall time of the policy call that made it")

    @model_validator(mode="before")
    @classmethod
    def _json_safe(cls, data: Any) -> Any:
        texts = ("step", "raw", "message", "feedback", "reason", "category", "policy_error")
        return _sanitize_fields(data, cls, texts, ("policy_meta",))


class EpisodeRecord(BaseModel):
    """One finished episode: one line of ``episodes.jsonl``."""

    model_config = ConfigDict(extra="allow")

    schema_version: int = SCHEMA_VERSION
    episode_id: str
    split: str
    task_type: str
    type_label: str
    scene: int | None = None
    seed: int = 0
    success: bool
    steps: list[StepRecord] = Field(default_factory=list)
    # Counts are whole numbers in [0, MAX_COUNT] (true, -7 or 10**30 would give a PL that means nothing).
    n_outputs: int = Field(
        default=0, ge=0, le=MAX_COUNT, strict=True, description="planner outputs, done and invalid included"
    )
    L: int = Field(
        default=0, ge=0, le=MAX_COUNT, strict=True, description="executed non-done steps (the L of PL)"
    )
    expert_length: int | None = Field(
        default=None, ge=0, le=MAX_COUNT, strict=True, description="L*: length of the upstream expert plan"
    )
    n_invalid: int = Field(default=0, ge=0, le=MAX_COUNT, strict=True)
    end_reason: EndReason
    first_step_invalid: bool = Field(
        default=False, description="the first output was invalid (episode failed)"
    )
    dropped_by_reference: bool = Field(
        default=False,
        description="the reference evaluator would leave this episode out of the SR denominator",
    )
    error: str | None = Field(default=None, description="why the episode crashed or timed out")
    error_kind: ErrorKind | None = Field(
        default=None,
        description="who failed: policy, backend, infra (retried by --resume) or record (schema 2+)",
    )
    goal_failures: list[str] = Field(
        default_factory=list, description="the goal conditions that failed, and why"
    )
    # None in records written before votabench counted them: their GC is absent, never 0.
    goal_conditions_met: int | None = Field(
        default=None,
        ge=0,
        le=MAX_COUNT,
        strict=True,
        description="goal conditions that hold on the final state (0 for a crash)",
    )
    goal_conditions_total: int | None = Field(
        default=None,
        ge=0,
        le=MAX_COUNT,
        strict=True,
        description="the episode's goal conditions (GC = met / total)",
    )
    timings: dict[str, float] = Field(default_factory=dict, description="policy_s, env_s, total_s")

    @model_validator(mode="before")
    @classmethod
    def _json_safe(cls, data: Any) -> Any:
        return _sanitize_fields(data, cls, ("error",), ("goal_failures",))

    @model_validator(mode="after")
    def _goal_counts(self) -> EpisodeRecord:
        met, total = self.goal_conditions_met, self.goal_conditions_total
        if (met is None) != (total is None):
            raise ValueError("goal_conditions_met and goal_conditions_total go together (both or neither)")
        if met is not None and total is not None and met > total:
            raise ValueError(f"goal_conditions_met ({met}) exceeds goal_conditions_total ({total})")
        return self

    @property
    def crashed(self) -> bool:
        return self.end_reason in ("error", "timeout")

    @property
    def retryable(self) -> bool:
        """An infrastructure failure: ``--resume`` runs this episode again."""
        return self.error_kind == "infra"


def encode_record(rec: EpisodeRecord) -> tuple[str, EpisodeRecord]:
    """The JSON line of ``rec``, and the record it holds.

    Records are sanitised when built, so this should always be ``rec`` itself; a value attached after
    construction that still cannot be written makes the record a stub (``error_kind="record"``) that
    keeps the episode's counts, so the run goes on and a resume does not retry it forever.
    """
    try:
        return rec.model_dump_json(), rec
    except Exception as e:
        stub = EpisodeRecord(
            episode_id=rec.episode_id,
            split=rec.split,
            task_type=rec.task_type,
            type_label=rec.type_label,
            scene=rec.scene,
            seed=rec.seed,
            success=False,
            n_outputs=rec.n_outputs,
            L=rec.L,
            expert_length=rec.expert_length,
            n_invalid=rec.n_invalid,
            end_reason="error",
            error=f"the episode's record could not be written: {type(e).__name__}: {str(e)[:300]}",
            error_kind="record",
            goal_conditions_met=None if rec.goal_conditions_total is None else 0,  # a crash meets none
            goal_conditions_total=rec.goal_conditions_total,
            timings={k: float(v) for k, v in rec.timings.items() if isinstance(v, (int, float))},
        )
        return stub.model_dump_json(), stub


# -------------------------------------------------------------------------------------------------
# The summary of a run


class TypeSummary(BaseModel):
    """SR/PL and counts of one type label (or of the whole run), as
    :func:`votabench.scoring.metrics.summarize`
    computes them; ``sr``, ``pl`` and ``mean_steps`` are None when there is no episode."""

    model_config = ConfigDict(extra="allow")

    n: int = 0
    n_success: int = 0
    sr: float | None = None
    pl: float | None = None
    n_invalid_outputs: int = 0
    n_crashed: int = 0
    mean_steps: float | None = None
    sr_reference_compatible: float | None = None
    n_dropped_by_reference: int = 0
    gc: float | None = Field(default=None, description="goal-condition success, percent")
    plw_gc: float | None = Field(default=None, description="path-length-weighted GC, percent")


class RunSummary(BaseModel):
    """``summary.json``: the metrics over a run's recorded episodes (last record of an id wins) and where
    the run stands. Written by the runner after every attempt; an older file (fewer fields) still reads."""

    model_config = ConfigDict(extra="allow")

    n_episodes: int = 0
    n_success: int = 0
    sr: float | None = None
    pl: float | None = None
    by_type: dict[str, TypeSummary] = Field(default_factory=dict)
    n_invalid_outputs: int = 0
    n_crashed: int = 0
    mean_steps: float | None = None
    sr_reference_compatible: float | None = None
    n_dropped_by_reference: int = 0
    n_without_expert_length: int = 0
    gc: float | None = Field(default=None, description="goal-condition success, percent")
    plw_gc: float | None = Field(default=None, description="path-length-weighted GC, percent")
    n_without_goal_conditions: int = Field(
        default=0, description="episodes left out of GC (records of a votabench that did not count them)"
    )
    n_duplicate_records: int = 0
    pl_length: str = "executed"
    n_selected: int | None = Field(default=None, description="episodes the run selects")
    n_recorded: int | None = None
    n_infra_errors: int = Field(default=0, description="retried by --resume: not complete while any remain")
    complete: bool | None = None
    interrupted: bool = False
    stop_reason: str | None = Field(default=None, description="why the run stopped early on its own")
    usage: dict[str, Any] | None = Field(
        default=None,
        description="tokens and latency of the model calls (votabench.scoring.usage); absent without any",
    )
    cache: dict[str, int] | None = Field(
        default=None,
        description="calls answered from the cache of model calls (hits) and sent to the model (misses)",
    )

    def to_json(self) -> str:
        """The file's text: the fields as computed (a field never set is left out), two-space indented."""
        return json.dumps(self.model_dump(mode="json", exclude_unset=True), indent=2) + "\n"


# -------------------------------------------------------------------------------------------------
# Manifests: one type for every stage

# 3: one manifest type for every stage (``stage``, the stage's spec in ``config``); eval's settings, at the
# top in versions 1 and 2, are all in ``config`` (a RunConfig). Older manifests are migrated when read
# (:func:`votabench.runs.rundir.manifest_from`).
MANIFEST_VERSION = 3
Stage = Literal["eval", "collect", "train"]
ConfigT = TypeVar("ConfigT")


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class Manifest(BaseModel, Generic[ConfigT]):
    """What a run of one stage was: ``manifest.json`` of an eval run, ``collect/manifest.json`` of a
    collection, ``votabench_train.json`` of a training. ``config`` is the stage's typed spec (eval's
    :class:`~votabench.runs.runspec.RunConfig`, the collector's ``CollectConfig``, the trainer's
      ``TrainRun``);
    a resume compares it with the recorded one (:func:`check_resume`). Each stage subclasses this with its
    ``stage`` and what else it records; anything a stage adds later is kept (``extra="allow"``)."""

    model_config = ConfigDict(extra="allow")

    schema_version: int = MANIFEST_VERSION
    stage: Stage
    created_at: str | None = Field(default_factory=_now, description="None for a migrated older manifest")
    config: ConfigT = Field(description="the stage's settings: what decides its results")
    recipe: Recipe | None = Field(
        default=None,
        description="how the prompts were made (votabench.policies.recipe), carried to evaluation",
    )
    packages: dict[str, str] = Field(default_factory=dict)
    git_commit: str | None = None
    # Set by the reader when the file was of an older layout (a resume rewrites it in this one).
    _migrated: bool = PrivateAttr(default=False)

    @property
    def migrated(self) -> bool:
        """Read from an older layout (and migrated by :func:`votabench.runs.rundir.manifest_from`)."""
        return self._migrated


class RunManifest(Manifest[RunConfig]):
    """An eval run: its :class:`~votabench.runs.runspec.RunConfig` (policy options without secrets), the
    episodes it selected and the data they came from; enough to reproduce it and to refuse resuming it
    with other settings."""

    stage: Literal["eval"] = "eval"
    episode_ids: list[str] = Field(default_factory=list)
    episodes_sha256: str = Field(default="", description="hash of the selected episodes' content")
    data: dict[str, Any] = Field(default_factory=dict, description="format version and digest of the sources")
    resolved: dict[str, Any] | None = Field(
        default=None,
        description="what the policy resolved at start beyond its options (the openai policy: the model as "
        "the server reports it, the base URL's identity without secrets); a resume refuses another",
    )
    cache: dict[str, Any] | None = Field(
        default=None,
        description="the cache of model calls the last attempt used (dir) and its hits and misses in it; "
        "not compared on resume",
    )
    policy_privileged: bool | None = Field(
        default=None,
        description="the policy declared privileged = True (it was given the episode's expert plan and the "
        "true state); None in manifests written before votabench recorded it",
    )

    # The manifest fields a resume compares besides the config: the selection and its data. (The recipe
    # and ``resolved`` too, where the recorded run has them: runs written before them resume as before.)
    COMPARED: ClassVar[tuple[str, ...]] = ("episode_ids", "episodes_sha256")

    # The settings every reader of a run needs, by their old names (they were top-level in version 2).
    @property
    def policy(self) -> str:
        return self.config.policy

    @property
    def policy_args(self) -> dict[str, Any]:
        return self.config.policy_args

    @property
    def backend(self) -> str:
        return self.config.backend

    @property
    def rules(self) -> str:
        return self.config.rules

    @property
    def observation(self) -> str:
        return self.config.observation

    @property
    def seed(self) -> int:
        return self.config.seed

    @property
    def split(self) -> str:
        return self.config.split


def differences(
    old: Mapping[str, Any], new: Mapping[str, Any], free: Collection[str] = (), prefix: str = ""
) -> list[str]:
    """``name (was X, now Y)`` for each entry of the JSON mappings ``old`` and ``new`` that differs, but
    those named in ``free``; nested mappings are compared entry by entry, named by their path
    (``policy_args.model``; ``free`` may name such a path)."""
    out: list[str] = []
    for key in [*old, *(k for k in new if k not in old)]:
        a, b = old.get(key), new.get(key)
        if f"{prefix}{key}" in free or a == b:
            continue
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += differences(a, b, free, f"{prefix}{key}.")
        else:
            out.append(f"{prefix}{key} (was {_shown(a)}, now {_shown(b)})")
    return out


def _shown(value: Any) -> str:
    if isinstance(value, list) and len(value) > 3:
        return f"{len(value)} items"
    if isinstance(value, str) and len(value) > 40:  # a digest, a long path: its start tells them apart
        return repr(value[:16] + "...")
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def check_resume(
    old: Manifest[Any],
    new: Manifest[Any],
    where: str | Path,
    *,
    error: type[Exception],
    hint: str,
    free: Collection[str] | None = None,
    also: Sequence[str] = (),
) -> None:
    """Refuse (``error``, one line naming each changed setting, then ``hint``) to resume the run recorded
    in ``old`` with the settings of ``new``. Compared: the config's fields but ``free`` (default: those its
    spec declares ``compared=False``), then the manifest fields ``also``."""
    if free is None:
        free = not_compared(type(new.config)) if dataclasses.is_dataclass(new.config) else frozenset()
    a, b = old.model_dump(mode="json"), new.model_dump(mode="json")
    diff = differences(a["config"], b["config"], free)
    diff += differences({k: a.get(k) for k in also}, {k: b.get(k) for k in also})
    if diff:
        verb = "differs" if len(diff) == 1 else "differ"
        raise error(f"cannot resume {where}: {', '.join(diff)} {verb} from the recorded run; {hint}")


# -------------------------------------------------------------------------------------------------
# Provenance helpers


def scrub_secrets(args: dict[str, Any]) -> dict[str, Any]:
    """``args`` as a manifest records them: no credential-named keys or token-like values, URLs redacted,
    known secret values masked (:mod:`votabench.runs.redact`)."""
    from votabench.runs.redact import scrub_options

    return scrub_options(args)


_PACKAGES = ("votabench", "gymnasium", "pydantic", "numpy", "pillow", "typer", "rich")


def package_versions(extra: tuple[str, ...] = ()) -> dict[str, str]:
    """The versions of Python and of the packages a run's results depend on (a fresh dict each call)."""
    return dict(_package_versions(tuple(extra)))


@functools.lru_cache(maxsize=8)  # read once per process: each read parses package metadata (50 ms a run)
def _package_versions(extra: tuple[str, ...]) -> dict[str, str]:
    import platform

    out = {"python": platform.python_version()}
    for name in (*_PACKAGES, *extra):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def git_commit(path: Path | None = None) -> str | None:
    """The commit of the votabench checkout (None for an installed wheel or without git)."""
    where = path or Path(__file__).resolve().parent.parent
    try:
        res = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if res.returncode != 0:
        return None
    return res.stdout.strip() or None


def episodes_digest(episodes: list[Any]) -> str:
    """sha256 over the selected episodes' full content, in order (detects changed data on resume)."""
    h = hashlib.sha256()
    for e in episodes:
        h.update(json.dumps(e.to_dict(), sort_keys=True).encode())
        h.update(b"\n")
    return h.hexdigest()


def data_provenance() -> dict[str, Any]:
    from votabench.data.build import FORMAT_VERSION
    from votabench.data.sources import UPSTREAM_COMMIT, sources_digest

    return {
        "format_version": FORMAT_VERSION,
        "sources_digest": sources_digest(),
        "upstream_commit": UPSTREAM_COMMIT,
    }


def json_schemas() -> dict[str, dict[str, Any]]:
    """JSON Schemas of the run records, keyed by model name."""
    models = (RunManifest, EpisodeRecord, StepRecord, RunSummary)
    return {m.__name__: m.model_json_schema() for m in models}


def export_json_schemas(out_dir: Path) -> list[Path]:
    """Write ``<Model>.schema.json`` for every run record model to ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, schema in json_schemas().items():
        p = out_dir / f"{name}.schema.json"
        p.write_text(json.dumps(schema, indent=2) + "\n")
        written.append(p)
    return written


__all__ = ["EpisodeRecord", "Manifest", "RunManifest", "RunSummary", "StepRecord"]
