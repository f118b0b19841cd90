"""Hostile files in ``submissions/`` and a strict schema (issue 16, items 4 and 15).

Each hostile file is one FAIL line, and every other file is still checked by ``validate --dir`` and
``build``. The command runs in a subprocess with a memory and time limit, so that a regression (reading
``/dev/zero`` whole, or blocking on a fifo) fails the test instead of the machine.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import SUBMISSIONS, reported_dict

from votabench.leaderboard.submission import SubmissionError, load_submission, parse_submission

HOSTILE = ("a-zero.json", "b-fifo.json", "c-dir.json", "d-deep.json", "e-digits.json", "f-link.json")


def _hostile_site(tmp_path: Path) -> Path:
    site = tmp_path / "leaderboard"
    subs = site / "submissions"
    subs.mkdir(parents=True)
    for p in SUBMISSIONS:
        shutil.copy(p, subs / p.name)
    (subs / "a-zero.json").symlink_to("/dev/zero")  # st_size 0: passes a size check made with stat()
    os.mkfifo(subs / "b-fifo.json")  # blocks forever when opened for reading
    (subs / "c-dir.json").mkdir()
    (subs / "d-deep.json").write_text("[" * 5000 + "]" * 5000)  # 10 KB, RecursionError in json
    (subs / "e-digits.json").write_text('{"schema_version": 1, "seed": ' + "9" * 5000 + "}")
    (subs / "f-link.json").symlink_to(SUBMISSIONS[0])  # even a link to a good file is refused
    return site


def _limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))


def _votabench(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "votabench", *args],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=_limits,
        check=False,
    )


def _fail_lines(out: str, name: str) -> list[str]:
    lines = out.splitlines()
    idx = [i for i, line in enumerate(lines) if line.startswith("FAIL") and name in line]
    # One line each: no continuation lines ("  - ...") follow a hostile file's FAIL line.
    return [lines[i] for i in idx if i + 1 == len(lines) or not lines[i + 1].startswith("  ")]


def test_validate_reports_each_hostile_file_and_checks_the_others(tmp_path: Path) -> None:
    site = _hostile_site(tmp_path)
    res = _votabench("leaderboard", "validate", "--dir", str(site))
    out = res.stdout + res.stderr
    assert res.returncode == 1, out
    assert "Traceback" not in out
    for name in HOSTILE:
        assert len(_fail_lines(res.stdout, name)) == 1, (name, out)
    assert "a-zero.json: is a symbolic link; a submission must be a regular file" in out
    assert "f-link.json: is a symbolic link" in out
    assert "b-fifo.json: is a fifo, not a regular file" in out
    assert "c-dir.json: is a directory, not a regular file" in out
    assert "d-deep.json: nested deeper than 32 levels" in out
    assert "e-digits.json: a number of 5000 characters (at most 40)" in out
    for p in SUBMISSIONS:
        assert f"ok   {site / 'submissions' / p.name}" in res.stdout
    assert f"{len(SUBMISSIONS)}/{len(SUBMISSIONS) + len(HOSTILE)} valid" in res.stdout


def test_build_reports_each_hostile_file_and_writes_nothing(tmp_path: Path) -> None:
    site = _hostile_site(tmp_path)
    res = _votabench("leaderboard", "build", "--dir", str(site))
    out = res.stdout + res.stderr
    assert res.returncode == 1 and "Traceback" not in out, out
    for name in HOSTILE:
        assert len(_fail_lines(res.stdout, name)) == 1, (name, out)
    assert f"refusing to build: {len(HOSTILE)} of {len(SUBMISSIONS) + len(HOSTILE)} files are invalid" in out
    assert not (site / "README.md").exists() and not (site / "index.html").exists()


def test_verify_skips_nothing_and_stops_at_nothing(tmp_path: Path) -> None:
    # The default verify lists the reproduced rows of the folder: a hostile file is a FAIL, not a crash.
    site = tmp_path / "leaderboard"
    (site / "submissions").mkdir(parents=True)
    (site / "submissions" / "c-dir.json").mkdir()
    os.mkfifo(site / "submissions" / "b-fifo.json")
    res = _votabench("leaderboard", "verify", "--dir", str(site))
    out = res.stdout + res.stderr
    assert res.returncode == 1 and "Traceback" not in out, out
    assert (
        len(_fail_lines(res.stdout, "c-dir.json")) == 1 and len(_fail_lines(res.stdout, "b-fifo.json")) == 1
    )


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="needs Linux's /proc")
def test_read_is_bounded_by_bytes_read(monkeypatch: pytest.MonkeyPatch) -> None:
    # /proc files are regular with st_size 0: the bound is on the bytes read, not what stat() says.
    import votabench.leaderboard.submission as submission

    monkeypatch.setattr(submission, "MAX_SUBMISSION_BYTES", 100)
    with pytest.raises(SubmissionError, match=r"status: more than 100 bytes; a submission may have at most"):
        load_submission("/proc/self/status")


# ------------------------------------------------------------------------------ 16.15 schema strictness
def _err(data: Any) -> str:
    raw = data if isinstance(data, str) else json.dumps(data)
    with pytest.raises(SubmissionError) as e:
        parse_submission(raw, origin="x.json")
    return str(e.value)


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("sr", "33.33", "Input should be a valid number"),
        ("sr", True, "Input should be a valid number"),
        ("n", "72", "Input should be a valid integer"),
        ("n", 72.0, "Input should be a valid integer"),
        ("n", False, "Input should be a valid integer"),
        ("n_success", 1.0, "Input should be a valid integer"),
    ],
)
def test_numbers_are_numbers(field: str, value: Any, words: str) -> None:
    row = reported_dict("seen", 100.0)
    row["splits"]["seen"]["by_type"]["Examine & Light"][field] = value
    msg = _err(row)
    assert f"splits.seen.by_type.Examine & Light.{field}: {words}" in msg


def test_an_int_is_a_valid_float_score() -> None:
    # Decided: SR/PL are JSON numbers, so 100 (an int) is a valid 100.0; strings and booleans are not.
    row = reported_dict("seen", 100.0)
    row["splits"]["seen"]["overall"]["sr"] = 100
    assert parse_submission(json.dumps(row)).splits["seen"].overall.sr == 100.0


@pytest.mark.parametrize("value", [True, 1.0, "1"])
def test_schema_version_must_be_the_integer(value: Any) -> None:
    row = reported_dict("seen", 100.0)
    row["schema_version"] = value
    assert f"unknown schema_version {value!r}" in _err(row)


@pytest.mark.parametrize(
    ("where", "value", "words"),
    [
        ("citation.title", "t" * 3_000_000, "String should have at most 300 characters"),
        ("citation.title", "t" * 301, "String should have at most 300 characters"),
        ("label", "l" * 81, "String should have at most 80 characters"),
        ("citation.authors", ["a"] * 51, "List should have at most 50 items"),
        ("notes", "n" * 2001, "String should have at most 2000 characters"),
    ],
)
def test_strings_and_lists_are_bounded(where: str, value: Any, words: str) -> None:
    row = reported_dict("seen", 100.0)
    obj = row
    *path, key = where.split(".")
    for part in path:
        obj = obj[part]
    obj[key] = value
    assert f"{where}: {words}" in _err(row)


def test_settings_are_bounded() -> None:
    row = reported_dict("seen", 100.0)
    row["settings"] = {f"k{i}": i for i in range(150_000)}
    assert "settings: Dictionary should have at most 32 items" in _err(row)
    row["settings"] = {"k" * 65: 1}
    assert "[key]: String should have at most 64 characters" in _err(row)
    row["settings"] = {"k": "v" * 201}
    assert "settings.k: String should have at most 200 characters" in _err(row)


@pytest.mark.parametrize("name", ["ok-name\n", "ok-name\r", "\nok-name", "Ok-name", "ok name"])
def test_name_pattern_is_anchored(name: str) -> None:
    row = reported_dict("seen", 100.0)
    row["name"] = name
    assert "  - name: " in _err(row) and "use lower-case letters" in _err(row)


def test_git_commit_pattern_is_anchored() -> None:
    from lb_helpers import committed

    data = committed("votabench-random")
    data["provenance"]["git_commit"] = data["provenance"]["git_commit"] + "\n"
    assert "is not a git commit hash" in _err(data)


def test_duplicate_keys_are_refused() -> None:
    row = json.dumps(reported_dict("seen", 100.0))
    twice = row.replace('"label": "Test row"', '"label": "Test row", "label": "Other row"', 1)
    assert "x.json: duplicate key 'label' in one object" in _err(twice)
    nested = row.replace('"year": 2025', '"year": 2025, "year": 1999', 1)
    assert "duplicate key 'year'" in _err(nested)


def test_huge_and_infinite_numbers_are_refused() -> None:
    row = json.dumps(reported_dict("seen", 100.0))
    assert "a number of 500 characters (at most 40)" in _err(
        row.replace('"year": 2025', '"year": ' + "1" * 500)
    )
    assert "1e999 is out of range" in _err(row.replace('"sr": 100.0', '"sr": 1e999', 1))
