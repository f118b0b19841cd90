"""The one run-directory reader: its policy for torn, damaged and duplicate lines, and versions."""

from __future__ import annotations

import json
import shutil

import pytest
from results_helpers import make_run

from votabench.runs.rundir import RunDirError, read_run, read_summary
from votabench.scoring import metrics


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("rd") / "replay", "replay", limit=6)


@pytest.fixture
def copy(run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(run, out)
    # These copies get damaged on purpose: without a summary.json, frames_plugin does not check them.
    (out / "summary.json").unlink()
    return out


def lines(path):
    return (path / "episodes.jsonl").read_text().splitlines()


def write(path, rows, tail=""):
    (path / "episodes.jsonl").write_text("".join(r + "\n" for r in rows) + tail)


def test_a_clean_run_reads_whole(run):
    manifest, records, problems = read_run(run)
    assert manifest.policy == "replay" and len(records) == 6 and problems == []
    assert metrics.summarize(records)["n_success"] == read_summary(run).n_success


def test_a_torn_last_line_is_skipped_and_listed_never_fatal(copy):
    rows = lines(copy)
    write(copy, rows[:5], tail=rows[5][:40])
    for strict in (True, False):
        _, records, problems = read_run(copy, strict=strict)
        assert len(records) == 5
        assert [(p.kind, p.line) for p in problems] == [("torn_tail", 6)]
    assert (copy / "episodes.jsonl").read_text().endswith(rows[5][:40])  # read-only: nothing repaired


def test_a_damaged_complete_line_is_an_error_naming_it_unless_lenient(copy):
    rows = lines(copy)
    write(copy, [rows[0], "{not json", rows[2], json.dumps({"episode_id": "x", "success": "maybe"}), rows[4]])
    with pytest.raises(RunDirError, match=r"episodes.jsonl:2: not JSON"):
        read_run(copy)
    _, records, problems = read_run(copy, strict=False)
    assert len(records) == 3
    assert [(p.kind, p.line) for p in problems] == [("corrupt", 2), ("invalid", 4)]
    assert "not a valid episode record" in str(problems[1]) and str(problems[1]).startswith(
        "episodes.jsonl:4"
    )


def test_duplicates_keep_the_last_record_at_the_first_position_as_summary_counts(copy):
    rows = lines(copy)
    changed = json.loads(rows[1])
    changed["success"] = not changed["success"]
    write(copy, [*rows, json.dumps(changed)])
    _, records, problems = read_run(copy)
    assert [r.episode_id for r in records] == [json.loads(r)["episode_id"] for r in rows]
    assert records[1].success == changed["success"]
    assert [(p.kind, p.line) for p in problems] == [("duplicate", 7)]
    raw = [json.loads(r) for r in [*rows, json.dumps(changed)]]
    deduped, n_dup = metrics.dedupe(raw)
    assert n_dup == 1 and deduped == records  # dedupe reads dicts through the same loader
    assert metrics.summarize(records) == metrics.summarize(raw) | {"n_duplicate_records": 0}


def test_a_record_of_a_newer_schema_is_refused(copy):
    rows = lines(copy)
    newer = json.loads(rows[0]) | {"schema_version": 99}
    write(copy, [json.dumps(newer), *rows[1:]])
    with pytest.raises(RunDirError, match="schema version 99 is newer"):
        read_run(copy)


def test_manifest_and_directory_errors_are_one_line(copy, tmp_path):
    with pytest.raises(RunDirError, match="not a directory"):
        read_run(tmp_path / "nope")
    (copy / "manifest.json").unlink()
    with pytest.raises(RunDirError, match=r"manifest\.json not found"):
        read_run(copy)
    manifest, records, problems = read_run(copy, require_manifest=False)
    assert manifest is None and len(records) == 6 and [p.kind for p in problems] == ["no_manifest"]
    (copy / "manifest.json").write_text("{}")
    with pytest.raises(RunDirError, match="not a valid run manifest"):
        read_run(copy)
