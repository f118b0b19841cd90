"""The submission schema: the exported JSON Schema is current, and bad files give clear errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import LEADERBOARD

from votabench.leaderboard.submission import (
    MAX_SUBMISSION_BYTES,
    SubmissionError,
    json_schema_text,
    load_submission,
    parse_submission,
)


def test_committed_schema_is_current() -> None:
    committed = (LEADERBOARD / "schema" / "submission.schema.json").read_text()
    assert committed == json_schema_text(), "run `votabench leaderboard schema` and commit the result"


def test_schema_describes_the_fields() -> None:
    schema = json.loads(json_schema_text())
    props = schema["properties"]
    for field in (
        "schema_version",
        "model",
        "method",
        "base_model",
        "settings",
        "source",
        "citation",
        "provenance",
        "splits",
    ):
        assert field in props
    assert props["source"]["enum"] == ["reported", "reproduced"]
    assert schema["additionalProperties"] is False


def test_valid_row_parses(reported: dict[str, Any]) -> None:
    sub = parse_submission(json.dumps(reported))
    assert sub.splits["seen"].overall.n == 549
    # canonical JSON round-trips
    assert parse_submission(sub.dump_json()) == sub


def _err(data: Any) -> str:
    raw = data if isinstance(data, str | bytes) else json.dumps(data)
    with pytest.raises(SubmissionError) as e:
        parse_submission(raw, origin="x.json")
    return str(e.value)


def test_malformed_json() -> None:
    msg = _err('{"schema_version": 1, "name": ')
    assert "x.json: not valid JSON" in msg and "line 1" in msg
    assert "expected a JSON object" in _err("[1, 2]")
    assert "not valid JSON" in _err(b"\xff\xfe\x00garbage")


def test_unknown_schema_version(reported: dict[str, Any]) -> None:
    reported["schema_version"] = 2
    msg = _err(reported)
    assert "unknown schema_version 2" in msg and "reads version(s) 1" in msg
    del reported["schema_version"]
    assert "unknown schema_version None" in _err(reported)


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_nan_and_infinity_are_rejected(reported: dict[str, Any], literal: str) -> None:
    text = json.dumps(reported).replace('"sr": 100.0', f'"sr": {literal}', 1)
    msg = _err(text)
    assert f"{literal} is not a valid score" in msg


@pytest.mark.parametrize(
    ("value", "words"), [(100.5, "less than or equal to 100"), (-0.1, "greater than or equal to 0")]
)
def test_out_of_range_scores(reported: dict[str, Any], value: float, words: str) -> None:
    reported["splits"]["seen"]["by_type"]["Heat & Place"]["pl"] = value
    msg = _err(reported)
    assert "splits.seen.by_type.Heat & Place.pl" in msg and words in msg


def test_counts_and_types(reported: dict[str, Any]) -> None:
    seen = reported["splits"]["seen"]
    seen["overall"]["n_success"] = 600
    assert "n_success (600) exceeds n (549)" in _err(reported)
    del seen["overall"]["n_success"]
    seen["by_type"]["Cook & Place"] = seen["by_type"].pop("Cool & Place")
    msg = _err(reported)
    assert "unknown task types ['Cook & Place']" in msg and "missing task types ['Cool & Place']" in msg


def test_unknown_split_and_extra_fields(reported: dict[str, Any]) -> None:
    reported["splits"]["train"] = reported["splits"]["seen"]
    assert "splits.train" in _err(reported)
    del reported["splits"]["train"]
    # Unknown keys are refused, never interpreted: a submission is data only.
    reported["__class__"] = "os.system"
    assert "__class__: Extra inputs are not permitted" in _err(reported)


def test_source_requirements(reported: dict[str, Any]) -> None:
    cit = reported.pop("citation")
    assert "a reported row needs a citation" in _err(reported)
    reported["citation"] = cit
    reported["source"] = "reproduced"
    assert "a reproduced row needs provenance" in _err(reported)


def test_bad_names_and_urls(reported: dict[str, Any]) -> None:
    reported["name"] = "../../etc/passwd"
    assert "use lower-case letters" in _err(reported)
    reported["name"] = "ok-name"
    reported["citation"]["url"] = "javascript:alert(1)"
    assert "citation.url" in _err(reported)


def test_episode_sequences_are_bounded(reported: dict[str, Any]) -> None:
    ep = {"id": "trial_T1#0", "seed": 0, "steps": ["find apple"] * 26}
    reported["splits"]["seen"]["episodes"] = [ep]
    assert "steps: List should have at most 25 items" in _err(reported)
    ep["steps"] = ["x" * 501]
    assert "step 1 is 501 characters long" in _err(reported)
    ep["steps"] = ["find apple"]
    ep["policy_errors"] = [3]
    assert "policy_errors [3] point past the 1 steps" in _err(reported)


def test_oversized_file_is_refused_before_reading(tmp_path: Path, reported: dict[str, Any]) -> None:
    p = tmp_path / "big.json"
    text = json.dumps(reported)
    p.write_text(text[:-1] + ', "notes": "' + "x" * MAX_SUBMISSION_BYTES + '"}')
    with pytest.raises(SubmissionError, match=r"big.json: [\d,]+ bytes; a submission may have at most"):
        load_submission(p)
    with pytest.raises(SubmissionError, match="cannot read"):
        load_submission(tmp_path / "missing.json")
