"""Versioned run records: what a run directory holds, as pydantic models with an exported JSON Schema.

A run directory is ``manifest.json`` (a :class:`RunManifest`), ``episodes.jsonl`` (one
:class:`EpisodeRecord` per finished episode) and ``summary.json`` (computed by :mod:`votabench.metrics`).
Metrics, reports, the leaderboard, the collector and the trainer all read these models, so a change of
meaning bumps :data:`SCHEMA_VERSION`.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

SCHEMA_VERSION = 1

# Why an episode ended. "done": the planner said done; "step_limit": 25 planner outputs;
# "first_step_invalid": the first output was invalid (the reference drops such episodes, we count them
# as failures); "error": the policy or the backend raised; "timeout": a policy call or the episode ran
# past its time limit; "parser_crash": the reference's parser raised on an answer (`Action: []`) and,
# under rules empty_brackets="drop", the episode ended there as the reference ends it.
EndReason = Literal[
    "done", "step_limit", "first_step_invalid", "error", "timeout", "interrupted", "parser_crash"
]
StepKind = Literal["executed", "done", "invalid"]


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
    n_outputs: int = Field(default=0, description="planner outputs, done and invalid ones included")
    L: int = Field(default=0, description="executed non-done steps (the L of PL)")
    expert_length: int | None = Field(default=None, description="L*: length of the upstream expert plan")
    n_invalid: int = 0
    end_reason: EndReason
    first_step_invalid: bool = Field(
        default=False, description="the first output was invalid (episode failed)"
    )
    dropped_by_reference: bool = Field(
        default=False,
        description="the reference evaluator would leave this episode out of the SR denominator",
    )
    error: str | None = Field(default=None, description="why the episode crashed or timed out")
    goal_failures: list[str] = Field(
        default_factory=list, description="the goal conditions that failed, and why"
    )
    timings: dict[str, float] = Field(default_factory=dict, description="policy_s, env_s, total_s")

    @property
    def crashed(self) -> bool:
        return self.end_reason in ("error", "timeout")


class RunManifest(BaseModel):
    """What a run was: enough to reproduce it and to refuse resuming it with other settings."""

    model_config = ConfigDict(extra="allow")

    schema_version: int = SCHEMA_VERSION
    created_at: str = Field(default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds"))
    policy: str
    policy_args: dict[str, Any] = Field(
        default_factory=dict, description="constructor options, secrets removed"
    )
    backend: str = "symbolic"
    rules: str = "reference"
    observation: str = "text"
    seed: int = 0
    split: str
    config: dict[str, Any] = Field(
        default_factory=dict, description="episode selection, lanes, timeouts, ..."
    )
    episode_ids: list[str] = Field(default_factory=list)
    episodes_sha256: str = Field(default="", description="hash of the selected episodes' content")
    data: dict[str, Any] = Field(default_factory=dict, description="format version and digest of the sources")
    packages: dict[str, str] = Field(default_factory=dict)
    git_commit: str | None = None


# -------------------------------------------------------------------------------------------------
# Provenance helpers


def scrub_secrets(args: dict[str, Any]) -> dict[str, Any]:
    """``args`` as a manifest records them: no credential-named keys or token-like values, URLs redacted,
    known secret values masked (:mod:`votabench.redact`)."""
    from votabench.redact import scrub_options

    return scrub_options(args)


_PACKAGES = ("votabench", "gymnasium", "pydantic", "numpy", "pillow", "typer", "rich")


def package_versions(extra: tuple[str, ...] = ()) -> dict[str, str]:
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
    return {m.__name__: m.model_json_schema() for m in (RunManifest, EpisodeRecord, StepRecord)}


def export_json_schemas(out_dir: Path) -> list[Path]:
    """Write ``<Model>.schema.json`` for every run record model to ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, schema in json_schemas().items():
        p = out_dir / f"{name}.schema.json"
        p.write_text(json.dumps(schema, indent=2) + "\n")
        written.append(p)
    return written


# The leaderboard's submission schema is part of the record family; it lives in its own module (owned
# with the leaderboard) and is re-exported here so ``from votabench.records import Submission`` works.
from votabench.submission import Submission  # noqa: E402

__all__ = ["EpisodeRecord", "RunManifest", "StepRecord", "Submission"]
