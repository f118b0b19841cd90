"""``votabench.scoring.results``: the frames hold what the records hold, and groupby on them is
summary.json."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from results_helpers import Flaky, assert_frames_match_summary, make_run

from votabench.runs.rundir import read_run
from votabench.scoring import results
from votabench.scoring.results import EPISODE_COLUMNS, STEP_COLUMNS


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("runs")
    return {
        "expert": make_run(base / "expert", "expert", limit=40),
        "random": make_run(base / "random", "random", limit=40),
        # replay fails a few Heat/Cool episodes of seen (upstream plans that do not reach the goal here)
        "replay": make_run(base / "replay", "replay", types=["Heat & Place", "Cool & Place"]),
        "flaky": make_run(base / "flaky", "flaky", Flaky(), limit=60),
    }


@pytest.mark.parametrize("name", ["expert", "random", "replay", "flaky"])
def test_groupby_on_the_frames_gives_summary_json(runs, name):
    assert_frames_match_summary(runs[name])


def test_the_runs_cover_what_the_check_must_see(runs):
    replay = results.episodes(runs["replay"])
    assert 0 < replay.success.sum() < len(replay)  # successes and failures
    flaky = results.episodes(runs["flaky"])
    assert flaky.crashed.any() and (flaky.n_invalid > 0).any() and flaky.success.any()
    assert set(flaky[flaky.crashed].end_reason) == {"error"}
    assert flaky[flaky.crashed].error.str.startswith("policy: RuntimeError: flaky").all()
    assert (flaky[flaky.crashed].gc == 0.0).all()  # a crash meets none of its conditions
    assert results.episodes(runs["random"]).gc.notna().all()


def test_episode_frame_columns_and_values(runs):
    eps = results.episodes(runs["expert"])
    assert tuple(eps.columns) == EPISODE_COLUMNS
    assert len(eps) == 40 and eps.episode_id.is_unique
    assert (eps.run == "expert").all() and (eps.split == "seen").all()
    assert eps.success.all() and (eps.pl_weight == 1.0).all()
    assert (eps.gc == 1.0).all() and (eps.plw_gc == 1.0).all()
    assert (eps.goal_conditions_met == eps.goal_conditions_total).all() and (
        eps.goal_conditions_total >= 1
    ).all()
    assert str(eps.expert_length.dtype) == "Int64" and (eps.expert_length >= 1).all()
    # the frame is the records, in record order
    _, records, _ = read_run(runs["expert"])
    assert list(eps.episode_id) == [r.episode_id for r in records]
    assert list(eps.L) == [r.L for r in records]


def test_step_frame_has_one_row_per_output_with_tokens(runs):
    st = results.steps(runs["flaky"])
    assert tuple(st.columns) == STEP_COLUMNS
    assert set(st.kind) <= {"executed", "done", "invalid"} and "invalid" in set(st.kind)
    bad = st[st.kind == "invalid"]
    assert (bad.policy_error == "unparsable output").all() and (bad.raw == "???").all()
    assert (st.completion_tokens == 7).all()
    assert (st.prompt_tokens == 100 + st["index"]).all()
    assert results.steps(runs["expert"]).prompt_tokens.isna().all()  # no tokens where none are reported


def test_frames_of_several_runs_concatenate(runs):
    import pandas as pd

    both = pd.concat([results.episodes(runs["expert"]), results.episodes(runs["random"])])
    sr = both.groupby("run").success.mean() * 100
    assert sr.to_dict() == {"expert": 100.0, "random": 0.0}


def test_importing_votabench_does_not_import_pandas():
    code = (
        "import sys, votabench, votabench.scoring.results, votabench.scoring.compare, votabench.runs.rundir, "
        "votabench.cli.main\n"
        "heavy = [m for m in ('pandas', 'matplotlib', 'scipy') if m in sys.modules]\n"
        "print(heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.replace("'", '"')) == []


def test_the_check_fails_on_a_summary_that_disagrees(runs, tmp_path):
    import shutil

    run = tmp_path / "edited"
    shutil.copytree(runs["replay"], run)
    summary = json.loads((run / "summary.json").read_text())
    summary["by_type"]["Heat & Place"]["n_success"] += 1
    (run / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(AssertionError):
        assert_frames_match_summary(run)
    shutil.rmtree(run)  # edited on purpose: not a run for frames_plugin to check
