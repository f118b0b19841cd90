"""The leaderboard submission: one JSON file per row of the leaderboard, versioned and schema-checked.

A submission holds per-split, per-type SR and PL (percent, the paper's layout) with their episode counts,
where the numbers came from (``source``: ``reported`` in a paper, with a citation, or ``reproduced`` by
votabench, with provenance) and, for reproduced rows, each episode's planner outputs so that
``votabench leaderboard verify`` can re-execute them on the symbolic backend.

A submission is data only: it is parsed as JSON and validated field by field; nothing in it is ever
imported, evaluated or executed. The JSON Schema in ``leaderboard/schema/`` is exported from these
models (``votabench leaderboard schema``).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from votabench.data.models import LABEL_ORDER
from votabench.errors import VotabenchError

SCHEMA_VERSION = 1
SUPPORTED_SCHEMA_VERSIONS = (SCHEMA_VERSION,)

# Splits a leaderboard row can report: the two evaluation splits of VoTa-Bench.
LeaderboardSplit = Literal["seen", "unseen"]
LEADERBOARD_SPLITS: tuple[str, ...] = ("seen", "unseen")

# Refuse bigger files before parsing them (a full two-split submission with random-length sequences is
# well under 1 MB; 4 MiB leaves room for verbose model outputs without inviting memory abuse).
MAX_SUBMISSION_BYTES = 4 * 1024 * 1024
# The evaluator stops after 25 planner outputs (its loop), so a longer sequence cannot be real.
MAX_OUTPUTS_PER_EPISODE = 25
MAX_STEP_CHARS = 500

NAME_RE = re.compile(r"^[a-z0-9][a-z0-9._-]{0,79}$")
COMMIT_RE = re.compile(r"^[0-9a-f]{7,40}$")


class SubmissionError(VotabenchError):
    """A submission file that cannot be read or does not match the schema; the message says where."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class Score(_Strict):
    """SR and PL (percent) over ``n`` episodes; ``n_success`` where the source gives counts."""

    n: int = Field(ge=0, description="Episodes in the denominator.")
    n_success: int | None = Field(
        default=None, ge=0, description="Successful episodes; required for reproduced rows."
    )
    sr: float = Field(ge=0.0, le=100.0, description="Success rate, percent.")
    pl: float = Field(ge=0.0, le=100.0, description="Path-length-weighted success rate, percent.")

    @model_validator(mode="after")
    def _success_le_n(self) -> Score:
        if self.n_success is not None and self.n_success > self.n:
            raise ValueError(f"n_success ({self.n_success}) exceeds n ({self.n})")
        return self


class EpisodeSteps(_Strict):
    """One episode's planner outputs, in order, exactly as they were given to the episode session.

    An invalid output is recorded as the step text the session received (``""`` for an unparsable
    response); the output containing ``done`` that ended the episode is included.
    """

    id: str = Field(min_length=1, max_length=200, description="Episode id, '<trial_id>#<repeat_idx>'.")
    seed: int = Field(ge=0, description="Seed of the episode's initial layout.")
    steps: list[str] = Field(max_length=MAX_OUTPUTS_PER_EPISODE)
    success: bool | None = Field(
        default=None, description="The recorded outcome, so verify can name the episode that differs."
    )
    policy_errors: list[int] = Field(
        default_factory=list,
        description="0-based indices of outputs that carried a policy or parse error (replayed as invalid).",
    )
    end: Literal["error", "timeout"] | None = Field(
        default=None, description="Set when the episode ended on a crash or a timeout, not by its steps."
    )

    @field_validator("steps")
    @classmethod
    def _short_steps(cls, steps: list[str]) -> list[str]:
        for i, s in enumerate(steps):
            if len(s) > MAX_STEP_CHARS:
                raise ValueError(f"step {i + 1} is {len(s)} characters long (at most {MAX_STEP_CHARS})")
        return steps

    @model_validator(mode="after")
    def _error_indices(self) -> EpisodeSteps:
        bad = [i for i in self.policy_errors if not 0 <= i < len(self.steps)]
        if bad:
            raise ValueError(f"policy_errors {bad} point past the {len(self.steps)} steps")
        return self


class SplitResult(_Strict):
    """Scores of one split: each of the six task types and the overall row, plus optional sequences."""

    by_type: dict[str, Score] = Field(description="Keyed by the type labels, e.g. 'Heat & Place'.")
    overall: Score
    n_invalid_outputs: int | None = Field(default=None, ge=0)
    n_crashed: int | None = Field(default=None, ge=0)
    episodes: list[EpisodeSteps] | None = Field(
        default=None, description="Per-episode planner outputs (reproduced rows), in split order."
    )

    @field_validator("by_type")
    @classmethod
    def _all_types(cls, by_type: dict[str, Score]) -> dict[str, Score]:
        unknown = sorted(set(by_type) - set(LABEL_ORDER))
        missing = [lab for lab in LABEL_ORDER if lab not in by_type]
        if unknown or missing:
            parts = []
            if unknown:
                parts.append(f"unknown task types {unknown}")
            if missing:
                parts.append(f"missing task types {missing}")
            raise ValueError("; ".join(parts) + f" (the six types are {list(LABEL_ORDER)})")
        return {lab: by_type[lab] for lab in LABEL_ORDER}


class Citation(_Strict):
    """Where reported numbers were published."""

    title: str
    authors: list[str] = Field(min_length=1)
    year: int = Field(ge=1900, le=2100)
    url: str = Field(pattern=r"^https?://\S+$")
    where: str = Field(description="Which table or figure, e.g. 'Table 1 (seen), Table 2 (unseen)'.")


class Provenance(_Strict):
    """What produced reproduced numbers: enough to rerun them."""

    votabench_version: str
    git_commit: str | None = Field(default=None, description="Commit of the votabench checkout, if any.")
    data: dict[str, str | int] = Field(
        description="The data the run used: upstream commit, sources digest, build format, episode hashes."
    )
    backend: str = Field(description="Backend that ran the episodes, e.g. 'symbolic'.")
    rules: str = Field(description="Rule preset of the backend and session, e.g. 'reference'.")
    rule_flags: dict[str, bool | int | float | str] | None = Field(
        default=None, description="Every rule flag the preset resolved to when the row was produced."
    )
    observation: str | None = None
    seed: int
    policy: str
    policy_args: dict[str, Any] = Field(default_factory=dict)
    packages: dict[str, str] = Field(default_factory=dict)
    created_at: str | None = None

    @field_validator("git_commit")
    @classmethod
    def _commit(cls, v: str | None) -> str | None:
        if v is not None and not COMMIT_RE.match(v):
            raise ValueError(f"{v!r} is not a git commit hash")
        return v


class Inconsistency(_Strict):
    """A consistency check that a *published* row fails, acknowledged so the row can be kept verbatim."""

    key: str = Field(description="The finding's key, as `votabench leaderboard validate` prints it.")
    note: str


class Submission(_Strict):
    """One leaderboard row (both splits where available)."""

    schema_version: Literal[1] = SCHEMA_VERSION
    name: str = Field(description="Unique id, lower-case; the file is leaderboard/submissions/<name>.json.")
    label: str = Field(min_length=1, max_length=80, description="Row name shown in the tables.")
    model: str = Field(min_length=1, max_length=120)
    method: str = Field(
        min_length=1, max_length=80, description="zero-shot, ICL, SFT, DPO, D²PO, oracle, ..."
    )
    base_model: str | None = Field(default=None, max_length=120)
    settings: dict[str, bool | int | float | str | None] = Field(default_factory=dict)
    source: Literal["reported", "reproduced"]
    baseline: bool = Field(
        default=False,
        description="A reference point (oracle, replay of expert plans, random), not a planner competing: "
        "ranked, but never shaded as a column's best.",
    )
    citation: Citation | None = None
    provenance: Provenance | None = None
    splits: dict[LeaderboardSplit, SplitResult] = Field(min_length=1)
    published_inconsistencies: list[Inconsistency] = Field(default_factory=list)
    notes: str | None = Field(default=None, max_length=2000)

    @field_validator("name")
    @classmethod
    def _slug(cls, v: str) -> str:
        if not NAME_RE.match(v):
            raise ValueError(f"{v!r}: use lower-case letters, digits, '.', '_' and '-' (at most 80)")
        return v

    @field_validator("settings")
    @classmethod
    def _finite_settings(cls, v: dict[str, Any]) -> dict[str, Any]:
        for key, value in v.items():
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"setting {key!r} is {value}")
        return v

    @model_validator(mode="after")
    def _source_requirements(self) -> Submission:
        if self.source == "reported" and self.citation is None:
            raise ValueError("a reported row needs a citation")
        if self.source == "reproduced":
            if self.provenance is None:
                raise ValueError("a reproduced row needs provenance")
            missing = [s for s, r in self.splits.items() if not r.episodes]
            if missing:
                raise ValueError(
                    f"a reproduced row carries its episodes' steps; split(s) {missing} have none"
                )
            if self.published_inconsistencies:
                raise ValueError("only reported rows may acknowledge published inconsistencies")
        return self

    def dump_json(self) -> str:
        """Canonical JSON: stable key order, one episode per line, so diffs stay readable and files small."""
        return _compact_dumps(self.model_dump(mode="json", exclude_none=True)) + "\n"


def _compact_dumps(value: Any, indent: str = "", key: str | None = None) -> str:
    # Readable and small: containers of scalars, and each episode, go on one line.
    one_line = json.dumps(value, ensure_ascii=False, separators=(", ", ": "))
    scalar = (str, int, float, bool, type(None))
    leaf = isinstance(value, dict | list) and all(
        isinstance(v, scalar) for v in (value.values() if isinstance(value, dict) else value)
    )
    if not isinstance(value, dict | list) or leaf or key == "episode":
        return one_line
    inner = indent + "  "
    if isinstance(value, list):
        child = "episode" if key == "episodes" else None
        body = ",\n".join(inner + _compact_dumps(v, inner, child) for v in value)
        return "[\n" + body + "\n" + indent + "]" if value else "[]"
    body = ",\n".join(
        f"{inner}{json.dumps(k, ensure_ascii=False)}: {_compact_dumps(v, inner, k)}" for k, v in value.items()
    )
    return "{\n" + body + "\n" + indent + "}" if value else "{}"


def _reject_constant(name: str) -> float:
    raise SubmissionError(f"{name} is not a valid score (JSON has no NaN or Infinity)")


def parse_submission(raw: bytes | str, origin: str = "<submission>") -> Submission:
    """Parse and schema-check one submission. Raises ``SubmissionError`` naming the file and the field."""
    size = len(raw.encode() if isinstance(raw, str) else raw)
    if size > MAX_SUBMISSION_BYTES:
        raise SubmissionError(
            f"{origin}: {size:,} bytes; a submission may have at most {MAX_SUBMISSION_BYTES:,}"
        )
    try:
        data = json.loads(raw, parse_constant=_reject_constant)
    except SubmissionError as e:
        raise SubmissionError(f"{origin}: {e}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SubmissionError(f"{origin}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise SubmissionError(f"{origin}: expected a JSON object, got {type(data).__name__}")
    version = data.get("schema_version")
    if version not in SUPPORTED_SCHEMA_VERSIONS:
        raise SubmissionError(
            f"{origin}: unknown schema_version {version!r}; this votabench reads version(s) "
            f"{', '.join(map(str, SUPPORTED_SCHEMA_VERSIONS))} (upgrade votabench for newer files)"
        )
    try:
        return Submission.model_validate(data)
    except ValidationError as e:
        raise SubmissionError(
            f"{origin}: does not match the submission schema:\n{_format_errors(e)}"
        ) from None


def load_submission(path: str | Path) -> Submission:
    """Read a submission file (size-checked before it is read whole)."""
    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError as e:
        raise SubmissionError(f"{p}: cannot read ({e.strerror})") from None
    if size > MAX_SUBMISSION_BYTES:
        raise SubmissionError(f"{p}: {size:,} bytes; a submission may have at most {MAX_SUBMISSION_BYTES:,}")
    return parse_submission(p.read_bytes(), origin=str(p))


def _format_errors(e: ValidationError, limit: int = 12) -> str:
    lines = []
    for err in e.errors()[:limit]:
        loc = ".".join(str(x) for x in err["loc"]) or "(top level)"
        lines.append(f"  - {loc}: {err['msg']}")
    if e.error_count() > limit:
        lines.append(f"  ... and {e.error_count() - limit} more")
    return "\n".join(lines)


def json_schema() -> dict[str, Any]:
    """The JSON Schema of ``Submission`` (what ``leaderboard/schema/`` holds)."""
    schema = Submission.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema


def json_schema_text() -> str:
    return json.dumps(json_schema(), indent=2, ensure_ascii=False, sort_keys=True) + "\n"
