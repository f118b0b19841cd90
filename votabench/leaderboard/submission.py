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
import os
import re
import stat
import unicodedata
from itertools import accumulate
from pathlib import Path
from typing import Annotated, Any, Final, Literal, TypeGuard

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    StringConstraints,
    ValidationError,
    field_validator,
    model_validator,
)

from votabench.data.models import LABEL_ORDER
from votabench.errors import VotabenchError
from votabench.vocab import MAX_OUTPUTS

SCHEMA_VERSION: Final = 1  # Final: its type is Literal[1], the field below
SUPPORTED_SCHEMA_VERSIONS = (SCHEMA_VERSION,)

# Splits a leaderboard row can report: the two evaluation splits of VoTa-Bench.
LeaderboardSplit = Literal["seen", "unseen"]
LEADERBOARD_SPLITS: tuple[LeaderboardSplit, ...] = ("seen", "unseen")


def is_leaderboard_split(split: str) -> TypeGuard[LeaderboardSplit]:
    return split in LEADERBOARD_SPLITS


# Refuse bigger files (a full two-split submission with random-length sequences is well under 1 MB; 4 MiB
# leaves room for verbose model outputs without inviting memory abuse). At most this many bytes are read.
MAX_SUBMISSION_BYTES = 4 * 1024 * 1024
# JSON nesting (a submission needs 7 levels) and number length (a seed needs 20 characters), checked
# before any value is built, so that hostile files fail with one line instead of RecursionError.
MAX_DEPTH = 32
MAX_NUMBER_CHARS = 40
# The evaluator stops after 25 planner outputs (its loop), so a longer sequence cannot be real.
MAX_OUTPUTS_PER_EPISODE = MAX_OUTPUTS
MAX_STEP_CHARS = 500
MAX_EPISODES_PER_SPLIT = 5000

NAME_RE = re.compile(r"[a-z0-9][a-z0-9._-]{0,79}")  # fullmatch: no trailing newline slips through
COMMIT_RE = re.compile(r"[0-9a-f]{7,40}")
SHA256_RE = re.compile(r"[0-9a-f]{64}")
FULL_COMMIT_RE = re.compile(r"[0-9a-f]{40}")
URL_PATTERN = r"^https?://[A-Za-z0-9\-._~:/?#\[\]@!$&'()*+,;=%]+$"  # RFC 3986 characters only

# provenance.data: what `verify` checks (every key is required; an unknown key would be an unchecked claim).
DATA_KEYS = ("format_version", "sources_digest", "upstream_commit")
EPISODES_HASH = "episodes_sha256."

_NOT_ONE_LINE = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


class SubmissionError(VotabenchError):
    """A submission file that cannot be read or does not match the schema; the message says where."""


# Characters that show nothing, or change how the text around them shows: bidirectional controls
# (U+202E turns "GPT-4o" around), zero-width characters, other format characters, private-use and
# unassigned code points, spaces other than U+0020, and letters that render blank.
_BLANK_LETTERS = frozenset("\u115f\u1160\u3164\uffa0\u034f\u2800\u17b4\u17b5\u180e")
_HIDDEN_CATEGORIES = frozenset({"Cf", "Co", "Cn", "Cs", "Zl", "Zp"})


def hidden_char(c: str) -> bool:
    """Whether ``c`` is invisible or changes how the text around it shows (see above)."""
    if c.isascii():
        return False
    cat = unicodedata.category(c)
    return cat in _HIDDEN_CATEGORIES or cat == "Zs" or c in _BLANK_LETTERS


def char_name(c: str) -> str:
    """``U+202E (RIGHT-TO-LEFT OVERRIDE)``: a character named so a reader can see it."""
    return f"U+{ord(c):04X} ({unicodedata.name(c, 'unnamed')})"


def visible(s: str) -> str:
    """``s`` with every hidden character (:func:`hidden_char`) written as ``<U+XXXX>``, so it shows."""
    if s.isascii():
        return s
    return "".join(f"<U+{ord(c):04X}>" if hidden_char(c) else c for c in s)


def _one_line(v: str) -> str:
    # Shown in tables and lists: a newline or control character could start a new row or heading, and an
    # invisible or direction-changing one makes a string look like another.
    if _NOT_ONE_LINE.search(v):
        raise ValueError("must be one line of printable text (no newline or control character)")
    if not v.isascii():
        bad = next((c for c in v if hidden_char(c)), None)
        if bad is not None:
            raise ValueError(
                f"must be visible text: {char_name(bad)} is invisible or changes the direction of the text"
            )
    return v


_ONE_LINE = AfterValidator(_one_line)

# Latin look-alikes from other scripts (Cyrillic, Greek, Armenian, Cherokee), by what they look like.
# Unicode's confusables list has more; these are the ones a row name could pass for a Latin one with.
_LOOKALIKES = dict(
    zip(
        "АВСЕНІЈКМОРЅТХУЬаеорсухіјѕԁһԛԝӏѵΑΒΕΖΗΙΚΜΝΟΡΤΥΧαοριτυνχκՕՍՏօսհոլᎪᏴᏟᎬᎻᏆᎫᏦᎷᎾᏢᏚᎢᏔᏙᎳ",
        "ABCEHIJKMOPSTXYbaeopcyxijsdhqwlvABEZHIKMNOPTYXaopituvxkOUSouhnlABCEHIJKMOPSTWVW",
        strict=True,
    )
)


def _display_name(v: str) -> str:
    """A row's name (label, model, method): no ASCII look-alike from another script mixed into a Latin
    word (``GPT-4о`` with a Cyrillic о), and no compatibility form of an ASCII letter or digit (fullwidth
    ``Ｇ``, mathematical ``𝐆``): either makes one row's name pass for another's."""
    if v.isascii():
        return v
    for c in v:
        if not c.isascii() and unicodedata.category(c)[0] in "LN" and unicodedata.category(c) != "No":
            folded = unicodedata.normalize("NFKC", c)
            if folded.isascii() and folded.isalnum():
                raise ValueError(f"{char_name(c)} is a look-alike of {folded!r}: write {folded!r}")
    for word in v.split():
        latin = any(c.isascii() and c.isalpha() for c in word)
        alike = next((c for c in word if c in _LOOKALIKES), None)
        if latin and alike is not None:
            raise ValueError(
                f"{word!r} mixes Latin letters with {char_name(alike)}, a look-alike of "
                f"{_LOOKALIKES[alike]!r}: write the name in one script"
            )
    return v


def name_skeleton(s: str) -> str:
    """What a name looks like, for telling names apart: compatibility forms folded, case folded,
    look-alikes mapped to the Latin letters they resemble (and 0/O, 1/l/I, every dash to ``-``), marks,
    hidden characters and repeated spaces dropped. Two labels with one skeleton look the same."""
    folded = unicodedata.normalize("NFKD", unicodedata.normalize("NFKC", s))
    kept = (
        "-" if unicodedata.category(c) == "Pd" else _LOOKALIKES.get(c, c)
        for c in folded
        if not hidden_char(c) and unicodedata.category(c) != "Mn"
    )
    text = "".join(kept).casefold().translate(_DIGIT_LOOKALIKES)
    return " ".join(text.split())


_DIGIT_LOOKALIKES = str.maketrans({"0": "o", "1": "l", "i": "l", "|": "l"})
_DISPLAY = AfterValidator(_display_name)

# Bounded, one-line strings (by maximum length).
Line40 = Annotated[str, StringConstraints(min_length=1, max_length=40), _ONE_LINE]
Line64 = Annotated[str, StringConstraints(min_length=1, max_length=64), _ONE_LINE]
Line80 = Annotated[str, StringConstraints(min_length=1, max_length=80), _ONE_LINE]
Line100 = Annotated[str, StringConstraints(min_length=1, max_length=100), _ONE_LINE]
Line120 = Annotated[str, StringConstraints(min_length=1, max_length=120), _ONE_LINE]
# Row names shown in the tables: one line, and no look-alike characters (:func:`_display_name`).
Name80 = Annotated[str, StringConstraints(min_length=1, max_length=80), _ONE_LINE, _DISPLAY]
Name120 = Annotated[str, StringConstraints(min_length=1, max_length=120), _ONE_LINE, _DISPLAY]
Line200 = Annotated[str, StringConstraints(min_length=1, max_length=200), _ONE_LINE]
Line300 = Annotated[str, StringConstraints(min_length=1, max_length=300), _ONE_LINE]
Line500 = Annotated[str, StringConstraints(min_length=1, max_length=500), _ONE_LINE]
Key = Line64
_ScalarType = bool | int | float | str | None


def _scalar(max_length: int) -> PlainValidator:
    """A JSON scalar (strings bounded and on one line, floats finite), with one error message, not one
    per member of a union."""

    def check(v: Any) -> Any:
        if v is None or isinstance(v, bool | int):
            return v
        if isinstance(v, float):
            if not math.isfinite(v):
                raise ValueError(f"{v} is not a finite number")
            return v
        if isinstance(v, str):
            if len(v) > max_length:
                raise ValueError(f"String should have at most {max_length} characters")
            return _one_line(v)
        raise ValueError(f"must be a string, number, boolean or null, not {type(v).__name__}")

    return PlainValidator(check, json_schema_input_type=_ScalarType)


# A setting, published option or rule flag: a JSON scalar, strings short and on one line.
Scalar = Annotated[_ScalarType, _scalar(200)]
Flag = Annotated[_ScalarType, _scalar(64)]


class _Strict(BaseModel):
    # strict: "72", 72.0 and false are not the integer 72; a float field takes an int (100 is 100.0).
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)


class Score(_Strict):
    """SR and PL (percent) over ``n`` episodes; ``n_success`` where the source gives counts."""

    n: int = Field(ge=0, le=100_000, description="Episodes in the denominator.")
    n_success: int | None = Field(
        default=None, ge=0, description="Successful episodes; required for reproduced rows."
    )
    sr: float = Field(ge=0.0, le=100.0, description="Success rate, percent.")
    pl: float = Field(ge=0.0, le=100.0, description="Path-length-weighted success rate, percent.")
    # Reproduced rows only: `votabench leaderboard verify` recomputes both from the planner outputs.
    gc: float | None = Field(
        default=None, ge=0.0, le=100.0, description="Goal-condition success (ALFRED's GC), percent."
    )
    plw_gc: float | None = Field(
        default=None, ge=0.0, le=100.0, description="Path-length-weighted GC, percent."
    )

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

    id: Line200 = Field(description="Episode id, '<trial_id>#<repeat_idx>'.")
    seed: int = Field(ge=0, description="Seed of the episode's initial layout: the row's provenance.seed.")
    steps: list[str] = Field(max_length=MAX_OUTPUTS_PER_EPISODE)
    success: bool | None = Field(
        default=None, description="The recorded outcome, so verify can name the episode that differs."
    )
    policy_errors: list[int] = Field(
        default_factory=list,
        max_length=MAX_OUTPUTS_PER_EPISODE,
        description="0-based indices of outputs that carried a policy or parse error (replayed as invalid).",
    )
    end: Literal["error", "timeout", "parser_crash"] | None = Field(
        default=None,
        description="Set when the episode ended on a crash or a timeout, not by its steps; 'parser_crash': "
        "the reference evaluator's parser raised on the last output, which ended the episode (rules "
        "empty_brackets=drop).",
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

    by_type: dict[str, Score] = Field(
        max_length=len(LABEL_ORDER), description="Keyed by the type labels, e.g. 'Heat & Place'."
    )
    overall: Score
    n_invalid_outputs: int | None = Field(default=None, ge=0)
    n_crashed: int | None = Field(default=None, ge=0)
    episodes: list[EpisodeSteps] | None = Field(
        default=None,
        max_length=MAX_EPISODES_PER_SPLIT,
        description="Per-episode planner outputs (reproduced rows), in split order.",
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


def _scores(result: SplitResult) -> list[Score]:
    return [*result.by_type.values(), result.overall]


class Citation(_Strict):
    """Where reported numbers were published."""

    title: Line300
    authors: list[Line100] = Field(min_length=1, max_length=50)
    year: int = Field(ge=1900, le=2100)
    url: str = Field(max_length=500, pattern=URL_PATTERN)
    where: Line200 = Field(description="Which table or figure, e.g. 'Table 1 (seen), Table 2 (unseen)'.")


class Provenance(_Strict):
    """What produced reproduced numbers: enough to rerun them, and what ``verify`` checks."""

    votabench_version: Line40
    git_commit: str | None = Field(
        default=None, description="Commit of the votabench checkout, if any (informative: nothing checks it)."
    )
    data: dict[Line64, int | Line64] = Field(
        max_length=len(DATA_KEYS) + len(LEADERBOARD_SPLITS),
        description="The data the run used: format_version, sources_digest and upstream_commit, and "
        "'episodes_sha256.<split>' for each split of the row (verify checks every hash).",
    )
    backend: Line40 = Field(description="Backend that ran the episodes, e.g. 'symbolic'.")
    rules: Line200 = Field(description="Rule preset of the backend and session, e.g. 'reference'.")
    rule_flags: dict[Key, Flag] = Field(
        max_length=64, description="Every rule flag the preset resolved to when the row was produced."
    )
    observation: Line40 | None = None
    seed: int = Field(ge=0, description="The layout seed of every episode.")
    policy: Line80
    privileged: bool = Field(
        description="The policy declared privileged = True: it was given the episode's expert plan and the "
        "simulator's true state (the expert, replay). Only a baseline row may be privileged."
    )
    policy_args: dict[Key, Scalar] = Field(
        default_factory=dict,
        max_length=32,
        description="The policy's options that are safe to publish (model, temperature, ...).",
    )
    withheld_options: list[Key] = Field(
        default_factory=list,
        max_length=32,
        description="Names of the options the run had but submit did not publish (URLs, prompts, ...).",
    )
    packages: dict[Key, Line64] = Field(default_factory=dict, max_length=32)
    created_at: Line40 | None = None
    cache_hits: int | None = Field(
        default=None,
        ge=0,
        description="Model calls of the runs answered from a cache of model calls (votabench eval --cache) "
        "instead of the model; 0: every answer came from the model. Absent in submissions made before it.",
    )

    @field_validator("git_commit")
    @classmethod
    def _commit(cls, v: str | None) -> str | None:
        if v is not None and not COMMIT_RE.fullmatch(v):
            raise ValueError(f"{v!r} is not a git commit hash")
        return v

    @field_validator("data")
    @classmethod
    def _data(cls, data: dict[str, int | str]) -> dict[str, int | str]:
        for key, value in data.items():
            if key in ("sources_digest",) or key.startswith(EPISODES_HASH):
                if key.startswith(EPISODES_HASH) and key[len(EPISODES_HASH) :] not in LEADERBOARD_SPLITS:
                    raise ValueError(f"unknown key {key!r} (splits are {', '.join(LEADERBOARD_SPLITS)})")
                if not (isinstance(value, str) and SHA256_RE.fullmatch(value)):
                    raise ValueError(f"{key} {value!r} is not a sha256 hex digest")
            elif key == "upstream_commit":
                if not (isinstance(value, str) and FULL_COMMIT_RE.fullmatch(value)):
                    raise ValueError(f"upstream_commit {value!r} is not a 40-digit commit hash")
            elif key == "format_version":
                if not isinstance(value, int):
                    raise ValueError(f"format_version {value!r} is not an integer")
            else:
                raise ValueError(
                    f"unknown key {key!r}; the keys are {', '.join(DATA_KEYS)} and {EPISODES_HASH}<split>"
                )
        missing = [k for k in DATA_KEYS if k not in data]
        if missing:
            raise ValueError(f"lacks {', '.join(missing)} (verify checks the data against it)")
        return data


class Inconsistency(_Strict):
    """A consistency check that a *published* row fails, acknowledged so the row can be kept verbatim."""

    key: Line120 = Field(description="The finding's key, as `votabench leaderboard validate` prints it.")
    note: Line500


class Submission(_Strict):
    """One leaderboard row (both splits where available)."""

    schema_version: Literal[1] = SCHEMA_VERSION
    name: str = Field(description="Unique id, lower-case; the file is leaderboard/submissions/<name>.json.")
    label: Name80 = Field(description="Row name shown in the tables.")
    model: Name120
    method: Name80 = Field(description="zero-shot, ICL, SFT, DPO, D²PO, oracle, ...")
    base_model: Name120 | None = None
    settings: dict[Key, Scalar] = Field(default_factory=dict, max_length=32)
    source: Literal["reported", "reproduced"]
    baseline: bool = Field(
        default=False,
        description="A reference point (oracle, replay of expert plans, random), not a planner competing: "
        "ranked, but never shaded as a column's best.",
    )
    partial: bool = Field(
        default=False,
        description="A reproduced row of fewer episodes than its split(s) (an interrupted or limited run, "
        "submitted with --allow-partial): marked on the tables and ranked after the complete rows.",
    )
    citation: Citation | None = None
    provenance: Provenance | None = None
    splits: dict[LeaderboardSplit, SplitResult] = Field(min_length=1)
    published_inconsistencies: list[Inconsistency] = Field(default_factory=list, max_length=50)
    notes: str | None = Field(default=None, max_length=2000)

    @field_validator("schema_version", mode="before")
    @classmethod
    def _version_is_int(cls, v: Any) -> Any:
        if type(v) is not int:  # true == 1 in Python, and Literal[1] would take it
            raise ValueError(f"schema_version must be the integer {SCHEMA_VERSION}, got {v!r}")
        return v

    @field_validator("name")
    @classmethod
    def _slug(cls, v: str) -> str:
        if not NAME_RE.fullmatch(v):
            raise ValueError(f"{v[:100]!r}: use lower-case letters, digits, '.', '_' and '-' (at most 80)")
        return v

    @field_validator("settings")
    @classmethod
    def _human_goals(cls, v: dict[str, Any]) -> dict[str, Any]:
        # `votabench submit` refuses a run with templated goals; a hand-made row may not claim one either
        wording = v.get("goal_wording", "human")
        if wording != "human":
            raise ValueError(
                f"goal_wording {wording!r}: a leaderboard row reads the benchmark's human goals "
                "(templated goals are a diagnostic view)"
            )
        return v

    @model_validator(mode="after")
    def _source_requirements(self) -> Submission:
        if self.source == "reported":
            if self.citation is None:
                raise ValueError("a reported row needs a citation")
            if any(
                sc.gc is not None or sc.plw_gc is not None for r in self.splits.values() for sc in _scores(r)
            ):
                raise ValueError(
                    "a reported row carries no GC or PLW-GC: they are recomputed from planner outputs, "
                    "which only reproduced rows have"
                )
            if self.partial:
                raise ValueError("only reproduced rows can be partial")
        if self.source == "reproduced":
            prov = self.provenance
            if prov is None:
                raise ValueError("a reproduced row needs provenance")
            missing = [s for s, r in self.splits.items() if not r.episodes]
            if missing:
                raise ValueError(
                    f"a reproduced row carries its episodes' steps; split(s) {missing} have none"
                )
            if self.published_inconsistencies:
                raise ValueError("only reported rows may acknowledge published inconsistencies")
            if prov.privileged and not self.baseline:
                raise ValueError(
                    f"provenance.privileged: policy {prov.policy!r} was privileged (given the expert plan "
                    "and the true state); only a baseline row may be"
                )
            for split, r in self.splits.items():
                other = [ep for ep in r.episodes or () if ep.seed != prov.seed]
                if other:
                    raise ValueError(
                        f"split {split}: {len(other)} of {len(r.episodes or ())} episodes were run with "
                        f"another seed than provenance.seed {prov.seed} (e.g. {other[0].id} with seed "
                        f"{other[0].seed}); a row is one seed, every episode run with it"
                    )
            hashes = {k[len(EPISODES_HASH) :] for k in prov.data if k.startswith(EPISODES_HASH)}
            for split in self.splits:
                if split not in hashes:
                    raise ValueError(
                        f"provenance.data lacks {EPISODES_HASH}{split}, the hash of the {split} episodes "
                        "(verify checks it)"
                    )
            for extra in sorted(hashes - set(self.splits)):
                raise ValueError(
                    f"provenance.data has {EPISODES_HASH}{extra}, but the row has no {extra} split"
                )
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


def _number_text(s: str) -> None:
    if len(s) > MAX_NUMBER_CHARS:
        raise SubmissionError(f"a number of {len(s)} characters (at most {MAX_NUMBER_CHARS})")


def _parse_int(s: str) -> int:
    _number_text(s)
    return int(s)


def _parse_float(s: str) -> float:
    _number_text(s)
    v = float(s)
    if not math.isfinite(v):
        raise SubmissionError(f"{s} is out of range")
    return v


def _object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj = dict(pairs)
    if len(obj) != len(pairs):  # json would silently keep the last value
        seen: set[str] = set()
        for k, _ in pairs:
            if k in seen:
                raise SubmissionError(f"duplicate key {k[:80]!r} in one object")
            seen.add(k)
    return obj


# A string from its opening quote to its closing one, or to the end of the text when it never closes:
# every attempt that starts at a quote matches, so no quote is scanned from twice (linear; a pattern
# that may fail to match rescans the rest of the text from every quote of an unterminated string).
# The brackets of an unterminated string vanish with it; json.loads then reports the string.
_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*(?:"|\\?\Z)', re.S)
_NOT_BRACKET = re.compile(r"[^\[\]{}]+")
_DEPTH = {"[": 1, "{": 1, "]": -1, "}": -1}


def _check_depth(text: str) -> None:
    # Brackets outside strings, in C-speed passes: json (and pydantic after it) recurse per level.
    brackets = _NOT_BRACKET.sub("", _JSON_STRING.sub("", text))
    if brackets and max(accumulate(map(_DEPTH.__getitem__, brackets))) > MAX_DEPTH:
        raise SubmissionError(f"nested deeper than {MAX_DEPTH} levels")


def _loads(raw: bytes | str) -> Any:
    if isinstance(raw, bytes):
        try:
            raw = raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise SubmissionError(f"not valid JSON (not UTF-8: {e})") from None
    _check_depth(raw)
    try:
        return json.loads(
            raw,
            parse_constant=_reject_constant,
            parse_int=_parse_int,
            parse_float=_parse_float,
            object_pairs_hook=_object,
        )
    except json.JSONDecodeError as e:
        raise SubmissionError(f"not valid JSON ({e})") from None
    except RecursionError:  # not reached after _check_depth; kept so no input can raise it
        raise SubmissionError(f"nested deeper than {MAX_DEPTH} levels") from None


def parse_submission(raw: bytes | str, origin: str = "<submission>") -> Submission:
    """Parse and schema-check one submission. Raises ``SubmissionError`` naming the file and the field."""
    size = len(raw.encode() if isinstance(raw, str) else raw)
    if size > MAX_SUBMISSION_BYTES:
        raise SubmissionError(
            f"{origin}: {size:,} bytes; a submission may have at most {MAX_SUBMISSION_BYTES:,}"
        )
    try:
        data = _loads(raw)
    except SubmissionError as e:
        raise SubmissionError(f"{origin}: {e}") from None
    if not isinstance(data, dict):
        raise SubmissionError(f"{origin}: expected a JSON object, got {type(data).__name__}")
    version = data.get("schema_version")
    if type(version) is not int or version not in SUPPORTED_SCHEMA_VERSIONS:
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


_KINDS = (
    (stat.S_ISDIR, "directory"),
    (stat.S_ISFIFO, "fifo"),
    (stat.S_ISCHR, "character device"),
    (stat.S_ISBLK, "block device"),
    (stat.S_ISSOCK, "socket"),
)


def _not_regular(path: Path, mode: int) -> SubmissionError:
    if stat.S_ISLNK(mode):
        return SubmissionError(f"{path}: is a symbolic link; a submission must be a regular file")
    kind = next((name for test, name in _KINDS if test(mode)), "special file")
    return SubmissionError(f"{path}: is a {kind}, not a regular file")


def read_submission_bytes(path: str | Path) -> bytes:
    """The bytes of a submission file: a regular file (never a link, fifo or device), at most
    ``MAX_SUBMISSION_BYTES`` of them, however large the file claims or turns out to be."""
    p = Path(path)
    limit = MAX_SUBMISSION_BYTES
    try:
        st = os.lstat(p)
    except OSError as e:
        raise SubmissionError(f"{p}: cannot read ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise _not_regular(p, st.st_mode)
    if st.st_size > limit:
        raise SubmissionError(f"{p}: {st.st_size:,} bytes; a submission may have at most {limit:,}")
    # O_NOFOLLOW and O_NONBLOCK: a file swapped for a link or a fifo after lstat() cannot block or escape.
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        fd = os.open(p, flags | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise SubmissionError(f"{p}: cannot read ({e.strerror})") from None
    chunks: list[bytes] = []
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise _not_regular(p, mode)
        left = limit + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as e:
        raise SubmissionError(f"{p}: cannot read ({e.strerror})") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > limit:
        raise SubmissionError(f"{p}: more than {limit:,} bytes; a submission may have at most {limit:,}")
    return data


def load_submission(path: str | Path) -> Submission:
    """Read and schema-check a submission file (see :func:`read_submission_bytes`)."""
    return parse_submission(read_submission_bytes(path), origin=str(path))


def _format_errors(e: ValidationError, limit: int = 12) -> str:
    lines = []
    for err in e.errors()[:limit]:
        loc = ".".join(_short(str(x)) for x in err["loc"]) or "(top level)"
        lines.append(f"  - {loc}: {err['msg'].removeprefix('Value error, ')}")
    if e.error_count() > limit:
        lines.append(f"  ... and {e.error_count() - limit} more")
    return "\n".join(lines)


def _short(s: str, k: int = 60) -> str:
    return s if len(s) <= k else s[: k - 1] + "…"


def json_schema() -> dict[str, Any]:
    """The JSON Schema of ``Submission`` (what ``leaderboard/schema/`` holds)."""
    schema = Submission.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema


def json_schema_text() -> str:
    return json.dumps(json_schema(), indent=2, ensure_ascii=False, sort_keys=True) + "\n"
