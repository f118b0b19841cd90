"""Opt-in pytest plugin: after the session, check ``assert_frames_match_summary`` on every run directory
the tests wrote (in this process or through ``votabench eval`` subprocesses), e.g.

    PYTHONPATH=tests/results python -m pytest -p frames_plugin tests/runner tests/report

A directory counts as a run when it holds ``manifest.json``, ``episodes.jsonl`` and ``summary.json``.
The session fails when a readable run's frames disagree with its summary (the list says which and
why); a run the reader refuses (a test damaged a line on purpose) is listed as unreadable, not failed.
"""

from __future__ import annotations

import traceback
from pathlib import Path

import pytest

from votabench.runs.rundir import RunDirError


def _runs(base: Path) -> list[Path]:
    return sorted(
        p.parent
        for p in base.rglob("summary.json")
        if (p.parent / "episodes.jsonl").is_file() and (p.parent / "manifest.json").is_file()
    )


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    from results_helpers import assert_frames_match_summary

    base = session.config._tmp_path_factory.getbasetemp()  # type: ignore[attr-defined]
    runs, bad, unreadable = _runs(base), [], []
    for run in runs:
        try:
            assert_frames_match_summary(run)
        except RunDirError as e:
            unreadable.append(f"{run.relative_to(base)}: {e}")
        except AssertionError as e:
            where = traceback.extract_tb(e.__traceback__)[-1].line  # the check that failed
            why = (str(e).splitlines() or [""])[0][:160]
            bad.append(f"{run.relative_to(base)}: at `{where}` {why}".rstrip())
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    lines = [
        f"frames_plugin: {len(runs)} run directories, {len(bad)} disagree with summary.json, "
        f"{len(unreadable)} unreadable"
    ]
    lines += [f"  disagrees: {b}" for b in bad] + [f"  unreadable: {u}" for u in unreadable]
    if reporter is not None:
        reporter.write_line("\n".join(lines))
    if bad:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
