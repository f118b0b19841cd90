"""Templated goals (``--goal-wording template``) are a diagnostic view, never a leaderboard row: ``submit``
refuses such a run, and a hand-made row that says so is refused by the schema (so by ``validate`` too)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from lb_helpers import reported_dict

from votabench.cli.failures import run_app
from votabench.cli.main import app
from votabench.leaderboard.submission import SubmissionError, parse_submission
from votabench.leaderboard.submit import build_submission
from votabench.runner import RunConfig, Runner


def test_submit_refuses_a_run_with_templated_goals(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    human, template = tmp_path / "human", tmp_path / "template"
    Runner(RunConfig(policy="expert", split="seen", limit=3), human, progress=False).run()
    cfg = RunConfig(policy="expert", split="unseen", limit=3, goal_wording="template")
    Runner(cfg, template, progress=False).run()
    sub = build_submission([human], name="human-goals", allow_partial=True)  # the same run, human goals: fine
    assert sub.splits["seen"].overall.n == 3
    for dirs in ([template], [human, template]):
        with pytest.raises(SubmissionError, match=r"goal_wording 'template'; a leaderboard row reads the"):
            build_submission(dirs, name="templated", allow_partial=True)
    out = tmp_path / "sub.json"
    argv = ["submit", str(template), "--name", "templated", "--allow-partial", "--out", str(out)]
    assert run_app(app, argv) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "goal_wording 'template'" in err and not out.exists()


def test_a_row_claiming_templated_goals_is_refused() -> None:
    row = reported_dict()
    parse_submission(json.dumps(row))  # the row itself is valid
    row["settings"] = {"goal_wording": "human"}
    parse_submission(json.dumps(row))
    row["settings"] = {"goal_wording": "template"}
    with pytest.raises(SubmissionError, match=r"settings.*goal_wording 'template': a leaderboard row reads"):
        parse_submission(json.dumps(row))
