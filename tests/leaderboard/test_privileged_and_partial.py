"""Issue 21, items 6, 7, 9a and 9b, each reproduced first: a privileged run passes as a model row (and
its privilege can be edited away), a run with infrastructure errors passes as complete, an honest run
under ``empty_brackets=drop`` does not verify, and ``verify`` alone passes a duplicated episode."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import committed
from lb_policies import flaky
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.leaderboard.checks import validate
from votabench.leaderboard.submission import Submission, SubmissionError, parse_submission
from votabench.leaderboard.submit import build_submission
from votabench.leaderboard.verify import verify
from votabench.runner import RunConfig, Runner

DROP = "reference:empty_brackets=drop"
N = 60  # episodes per run: rows of them are partial, which every check here treats as a full row


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Seen-split runs of N episodes: the expert, random skills, a privileged user policy, a model whose
    answers crash the reference's parser (under the rules that then end the episode)."""
    base = tmp_path_factory.mktemp("runs")
    configs = {
        "expert": RunConfig(policy="expert", split="seen", limit=N),
        "random": RunConfig(policy="random", split="seen", limit=N),
        "peek": RunConfig(policy="lb_policies:PeekingPlanner", split="seen", limit=N),
        "brackets": RunConfig(policy="lb_policies:EmptyBrackets", split="seen", rules=DROP, limit=N),
    }
    for name, cfg in configs.items():
        Runner(cfg, base / name, progress=False).run()
    return {name: base / name for name in configs}


def _manifest(run: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((run / "manifest.json").read_text())
    return data


def _edited(run: Path, to: Path, **changes: Any) -> Path:
    shutil.copytree(run, to)
    manifest = _manifest(to)
    for key, value in changes.items():
        if key == "policy":
            manifest["config"]["policy"] = value
        elif value is None:
            manifest.pop(key, None)
        else:
            manifest[key] = value
    (to / "manifest.json").write_text(json.dumps(manifest))
    return to


# ------------------------------------------------------------------------------- 6. privileged policies
def test_the_manifest_records_the_policys_privilege(runs: dict[str, Path]) -> None:
    assert _manifest(runs["expert"])["policy_privileged"] is True
    assert _manifest(runs["random"])["policy_privileged"] is False
    assert _manifest(runs["peek"])["policy_privileged"] is True  # module:Class, privileged = True


def test_submit_refuses_a_privileged_run_as_a_model_row(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "gpt-5.json"
    cmd = [sys.executable, "-m", "votabench", "submit", str(runs["expert"]), "--name", "gpt-5"]
    res = subprocess.run(
        [*cmd, "--model", "gpt-5", "--allow-partial", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 2 and not out.exists(), res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert res.stderr.startswith(f"error: {runs['expert']}: policy 'expert' is privileged"), res.stderr
    assert "submit it as a reference point with --baseline" in res.stderr
    with pytest.raises(SubmissionError, match="policy 'lb_policies:PeekingPlanner' is privileged"):
        build_submission([runs["peek"]], name="peek", model="my-model", allow_partial=True)
    # As a baseline it is a row, and says what it was.
    sub = build_submission([runs["expert"]], name="expert", baseline=True, allow_partial=True)
    assert sub.baseline and sub.provenance is not None and sub.provenance.privileged
    assert validate(sub).ok
    honest = build_submission([runs["random"]], name="random", allow_partial=True)
    assert honest.provenance is not None and honest.provenance.privileged is False


def test_privilege_cannot_be_edited_out_of_a_manifest(runs: dict[str, Path], tmp_path: Path) -> None:
    # The class says so, whatever the manifest says.
    lied = _edited(runs["expert"], tmp_path / "lied", policy_privileged=False)
    with pytest.raises(SubmissionError, match="policy 'expert' is privileged"):
        build_submission([lied], name="x", allow_partial=True)
    # A class that does not load here: the manifest's record decides.
    gone = _edited(runs["peek"], tmp_path / "gone", policy="lb_policies_gone:PeekingPlanner")
    with pytest.raises(SubmissionError, match="is privileged"):
        build_submission([gone], name="x", allow_partial=True)
    # Neither can tell (an older manifest of a class that does not load): refused, not guessed.
    old = _edited(gone, tmp_path / "old", policy_privileged=None)
    with pytest.raises(SubmissionError, match="cannot tell whether policy 'lb_policies_gone:Peeking"):
        build_submission([old], name="x", allow_partial=True)


def _forged(data: dict[str, Any], **prov: Any) -> Submission:
    data = json.loads(json.dumps(data))
    data.update(baseline=False, model="gpt-5", label="GPT-5 (ours)", method="zero-shot")
    data["provenance"].update(prov)
    return Submission.model_validate(data)


def test_verify_rederives_privilege_from_the_policy_and_its_outputs(runs: dict[str, Path]) -> None:
    expert = build_submission([runs["expert"]], name="expert", baseline=True, allow_partial=True)
    expert_data = expert.model_dump(mode="json")
    # The schema: a privileged row is a baseline.
    bad = {**expert_data, "baseline": False}
    with pytest.raises(SubmissionError, match=r"provenance\.privileged: policy 'expert' was privileged"):
        parse_submission(json.dumps(bad).encode())
    # The label edited away, the policy named as it is: its class says otherwise.
    res = verify(_forged(expert_data, privileged=False))
    assert any(
        "provenance.privileged is false, but policy 'expert' (votabench.policies.builtin:ExpertPolicy) "
        "declares privileged = True" in d
        for d in res.differences
    ), res.differences
    # The name edited too: the outputs are the expert's (and the upstream plans, replay's).
    replay = committed("votabench-replay")
    replay["splits"]["seen"]["episodes"] = replay["splits"]["seen"]["episodes"][:N]
    replay["partial"] = True
    for source, twin in ((replay, "replay"), (expert_data, "expert")):
        res = verify(_forged(source, privileged=False, policy="openai"))
        want = f"of {N} episodes repeat the outputs of the privileged {twin!r} policy exactly"
        assert any(d.startswith("seen: ") and want in d for d in res.differences), res.differences
        assert not any("declares" in d for d in res.differences)  # openai is not privileged
    # An honest model row is not mistaken for one.
    honest = build_submission([runs["random"]], name="random", allow_partial=True)
    assert verify(honest).ok


# -------------------------------------------------------------------------- 7. infrastructure errors
@pytest.fixture(scope="module")
def flaky_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "flaky"
    res = CliRunner().invoke(
        app,
        [
            "eval",
            *("--policy", "lb_policies:FlakyServer", "--split", "seen", "--out", str(out)),
            *("--limit", "100", "--max-infra-errors", "0", "--no-progress"),
        ],
    )
    assert res.exit_code == 3, res.output  # the run is not complete
    return out


def test_a_run_with_infrastructure_errors_is_not_complete(flaky_run: Path, tmp_path: Path) -> None:
    summary = json.loads((flaky_run / "summary.json").read_text())
    n_infra = summary["n_infra_errors"]
    assert summary["complete"] is False and n_infra > 0
    res = subprocess.run(
        [
            *(sys.executable, "-m", "votabench", "submit", str(flaky_run)),
            *("--name", "flaky", "--out", str(tmp_path / "flaky.json")),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.strip() == (
        f"error: {flaky_run}: {n_infra} episodes ended on infrastructure errors, not by the model (the "
        "run is not complete; `votabench eval` exited 3): run them again with `votabench eval --resume`, "
        "or pass --allow-partial to submit the other episodes marked partial"
    )
    sub = build_submission([flaky_run], name="flaky", allow_partial=True)
    seen = sub.splits["seen"]
    assert sub.partial and seen.overall.n == 100 - n_infra
    assert seen.n_crashed == 0  # the infrastructure's failures are not the model's crashed episodes
    ids = {ep.id for ep in seen.episodes or ()}
    assert not any(flaky(i, 10) for i in ids) and len(ids) == 100 - n_infra
    report = validate(sub)
    assert report.ok and report.flags == [f"partial: seen covers {100 - n_infra} of 549 episodes"]
    assert verify(sub).ok


def test_a_summary_edited_to_look_complete_is_refused(flaky_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(flaky_run, run)
    summary = json.loads((run / "summary.json").read_text())
    n_infra = summary["n_infra_errors"]
    summary.update(complete=True, n_infra_errors=0)
    (run / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(SubmissionError, match=f"{n_infra} episodes ended on infrastructure errors"):
        build_submission([run], name="x")  # the records say so, whatever summary.json says
    with pytest.raises(SubmissionError, match=f"n_infra_errors = 0, but episodes.jsonl gives {n_infra}"):
        build_submission([run], name="x", allow_partial=True)


# ------------------------------------------------------------- 9a. a parser crash that ended an episode
def test_an_honest_run_under_empty_brackets_drop_verifies(runs: dict[str, Path]) -> None:
    sub = build_submission([runs["brackets"]], name="brackets", allow_partial=True)
    episodes = sub.splits["seen"].episodes or []
    crashed = [ep for ep in episodes if ep.end == "parser_crash"]
    assert 0 < len(crashed) < len(episodes) and all(len(ep.steps) == 2 for ep in crashed)
    assert sub.provenance is not None and sub.provenance.rule_flags["empty_brackets"] == "drop"
    assert validate(sub).ok
    res = verify(sub)
    assert res.ok, res.differences[:5]
    # Without the flag the episode does not end where it did: that is a difference, not a pass.
    data = sub.model_dump(mode="json", exclude_none=True)
    for ep in data["splits"]["seen"]["episodes"]:
        ep.pop("end", None)
    res = verify(Submission.model_validate(data))
    assert any("end without 'done'" in d for d in res.differences), res.differences[:3]


def test_a_parser_crash_claimed_under_rules_that_do_not_end_the_episode_is_a_difference(
    runs: dict[str, Path],
) -> None:
    sub = build_submission([runs["brackets"]], name="brackets", allow_partial=True)
    data = sub.model_dump(mode="json")
    prov = data["provenance"]
    prov["rules"], prov["rule_flags"]["empty_brackets"] = "reference", "regen"
    res = verify(Submission.model_validate(data))
    assert any("end without 'done'" in d for d in res.differences), res.differences[:3]


# -------------------------------------------------------------------- 9b. verify alone, duplicates
def test_verify_alone_refuses_a_duplicated_episode() -> None:
    data = committed("votabench-random")
    eps = data["splits"]["seen"]["episodes"]
    eps.insert(1, dict(eps[0]))
    sub = Submission.model_validate(data)
    res = verify(sub)
    assert res.differences == [f"seen: episode {eps[0]['id']} appears more than once"], res.differences
    assert not validate(sub).ok  # as validate says too
