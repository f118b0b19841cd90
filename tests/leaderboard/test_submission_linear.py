"""Every check of a submission is linear in its size (issue 21, item 2).

The depth pre-check rescanned to the end from every quote of an unterminated ``"\\"\\"\\"…`` string: 48 KB
took 20 s in ``validate`` and again in ``build``, and a 4 MiB file (under the size limit) about 38 h.
Each shape below is as large as a submission may be; the bound is generous (seconds, where quadratic
is hours).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from votabench.leaderboard.submission import MAX_SUBMISSION_BYTES, SubmissionError, parse_submission

N = MAX_SUBMISSION_BYTES - 64
SHAPES = {
    "unterminated-escaped-quotes": '{"schema_version": 1, "model": "' + '\\"' * (N // 2),
    "only-quotes": '"' * N,
    "escapes-then-backslash": '{"a": "' + "\\\\" * (N // 2) + "\\",
    "strings-in-a-list": "[" + '"",' * (N // 3) + '""]',
    "brackets-in-strings": '{"a": [' + '"[{",' * (N // 5) + '"x"]}',
    "unterminated-after-brackets": "[" * 20 + '"' + "[" * N,
    "deep": "[" * N,
}
WHY = {
    "unterminated-escaped-quotes": "Unterminated string",
    "only-quotes": "not valid JSON",
    "escapes-then-backslash": "Unterminated string",
    "strings-in-a-list": "expected a JSON object",
    "brackets-in-strings": "unknown schema_version",
    "unterminated-after-brackets": "Unterminated string",
    "deep": "nested deeper than 32 levels",
}


@pytest.mark.parametrize("shape", list(SHAPES))
def test_a_largest_hostile_submission_is_refused_in_linear_time(shape: str) -> None:
    text = SHAPES[shape]
    assert len(text.encode()) <= MAX_SUBMISSION_BYTES
    t0 = time.perf_counter()
    with pytest.raises(SubmissionError) as e:
        parse_submission(text)
    elapsed = time.perf_counter() - t0
    assert WHY[shape] in str(e.value) and "\n" not in str(e.value)
    assert elapsed < 20.0, elapsed  # about 1 s on the 2-core machine; quadratic: hours


def test_validate_and_build_refuse_it_in_seconds_without_a_traceback(tmp_path: Path) -> None:
    subs = tmp_path / "leaderboard" / "submissions"
    subs.mkdir(parents=True)
    (subs / "quotes.json").write_text(SHAPES["unterminated-escaped-quotes"])
    for command in ("validate", "build"):
        t0 = time.perf_counter()
        site = str(tmp_path / "leaderboard")
        cmd = [sys.executable, "-m", "votabench", "leaderboard", command, "--dir", site]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
        elapsed = time.perf_counter() - t0
        out = p.stdout + p.stderr
        assert p.returncode == 1 and "Traceback" not in out, out
        assert "quotes.json: not valid JSON (Unterminated string" in out
        assert elapsed < 60.0, (command, elapsed)
