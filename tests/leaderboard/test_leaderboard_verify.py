"""`verify` re-executes reproduced rows through EpisodeSession on the symbolic backend and recomputes SR/PL
exactly; a tampered score or an altered skill sequence is caught with a message that says what differs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import SUBMISSIONS, committed, reproduced_files
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.leaderboard.checks import validate
from votabench.leaderboard.submission import Submission, load_submission
from votabench.leaderboard.verify import VerifyError, verify

BASELINES = ("votabench-expert", "votabench-replay", "votabench-random")


def _seen_only(name: str) -> dict[str, Any]:
    """A committed reproduced row cut down to its seen split (halves the re-execution time)."""
    return committed(name)


def test_the_reproduced_baselines_are_committed_and_small() -> None:
    files = {p.stem: p for p in reproduced_files()}
    assert set(BASELINES) <= set(files)
    for name in BASELINES:
        sub = load_submission(files[name])
        assert files[name].stat().st_size < 1_000_000
        assert set(sub.splits) == {"seen", "unseen"}
        assert [len(sub.splits[s].episodes or ()) for s in ("seen", "unseen")] == [549, 646]
        assert sub.provenance is not None and sub.provenance.backend == "symbolic"
        assert sub.baseline  # reference points, not competitors


@pytest.mark.parametrize("path", reproduced_files(), ids=lambda p: p.name)
def test_verify_reproduces_every_reproduced_entry_exactly(path: Path) -> None:
    sub = load_submission(path)
    result = verify(sub)
    assert result.ok, "\n".join(result.differences)
    assert result.n_episodes == sum(len(r.episodes or ()) for r in sub.splits.values())
    for split, r in sub.splits.items():
        assert result.recomputed[split]["sr"] == pytest.approx(r.overall.sr, abs=1e-9)
        assert r.overall.gc is not None  # the committed rows carry GC, and verify reproduced it
        assert result.recomputed[split]["gc"] == pytest.approx(r.overall.gc, abs=1e-9)


def test_expert_row_is_what_the_expert_should_score() -> None:
    sub = load_submission(next(p for p in SUBMISSIONS if p.stem == "votabench-expert"))
    for r in sub.splits.values():
        assert r.overall.sr > 95.0 and r.overall.pl <= r.overall.sr
        # every goal condition of every episode met (the committed row carries GC; verify recomputes it)
        assert (r.overall.gc, r.overall.plw_gc) == (100.0, 100.0)


def test_one_changed_sr_is_caught_by_validate_and_verify() -> None:
    data = _seen_only("votabench-random")
    heat = data["splits"]["seen"]["by_type"]["Heat & Place"]
    old = heat["sr"]
    heat["sr"] = old + 100 / 107  # one more success, claimed in the SR only
    sub = Submission.model_validate(data)
    errors = validate(sub).errors
    assert any(
        f"seen Heat & Place: SR {old + 100 / 107:.4f} != 100·{heat['n_success']}/107" in e for e in errors
    )
    diffs = verify(sub).differences
    assert f"seen Heat & Place SR: submitted {old + 100 / 107:.4f}, re-executed {old:.4f}" in diffs


def test_a_consistently_inflated_row_is_caught_by_verify() -> None:
    # Scores raised everywhere so that the numbers agree with each other: only re-execution shows the lie.
    data = _seen_only("votabench-random")
    seen = data["splits"]["seen"]
    for sc in (seen["by_type"]["Examine & Light"], seen["overall"]):
        sc["n_success"] += 1
        sc["sr"] = 100 * sc["n_success"] / sc["n"]
    n_el = seen["by_type"]["Examine & Light"]["n_success"]
    sub = Submission.model_validate(data)
    errors = validate(sub).errors
    assert errors == [
        f"seen Examine & Light: the episode sequences record {n_el - 1} successes, the scores say "
        f"n_success = {n_el}  [seen/Examine & Light/episode-outcomes]"
    ]
    diffs = verify(sub).differences
    assert f"seen Examine & Light: submitted n_success = {n_el}, re-executed {n_el - 1}" in diffs
    assert any(d.startswith("seen Overall SR: submitted") for d in diffs)


def test_an_altered_skill_sequence_is_caught_by_verify() -> None:
    data = _seen_only("votabench-expert")
    eps = data["splits"]["seen"]["episodes"]
    ep = next(
        e for e in eps if e["success"] and len(e["steps"]) >= 3 and e["steps"][-2].startswith("put down")
    )
    ep["steps"].pop(-2)  # the final placement: the object never reaches its receptacle
    result = verify(Submission.model_validate(data))
    assert not result.ok
    line = next(d for d in result.differences if d.startswith(f"seen episode {ep['id']}:"))
    assert "submitted success=True, re-executed success=False (ended by done after" in line, line
    assert "goal:" in line  # says which goal condition failed
    assert any(" SR: submitted 100.0000, re-executed " in d for d in result.differences), result.differences


def test_sequences_that_do_not_end_where_they_say() -> None:
    data = _seen_only("votabench-expert")
    eps = data["splits"]["seen"]["episodes"]
    eps[0]["steps"] = [*eps[0]["steps"], "find apple"]  # an output after the episode's `done`
    eps[1]["steps"] = eps[1]["steps"][:-1]  # the final `done` removed: the episode never ends
    diffs = verify(Submission.model_validate(data)).differences
    n0 = len(eps[0]["steps"])
    assert (
        f"seen episode {eps[0]['id']}: the sequence has {n0} outputs, "
        f"but the episode ended after {n0 - 1} (done)" in diffs
    )
    n1 = len(eps[1]["steps"])
    assert (
        f"seen episode {eps[1]['id']}: the sequence's {n1} outputs end without 'done' or the 25-output limit"
    ) in diffs
    assert "seen: 2 of 549 episodes were not re-executed" in diffs


def test_reported_rows_have_nothing_to_verify() -> None:
    sub = load_submission(next(p for p in SUBMISSIONS if p.stem == "paper-gpt-4o"))
    with pytest.raises(VerifyError, match="reported row: it carries no planner outputs"):
        verify(sub)


def test_verify_cli_fails_loudly_on_a_tampered_file(tmp_path: Path) -> None:
    data = _seen_only("votabench-replay")
    data["splits"]["seen"]["overall"]["pl"] = round(data["splits"]["seen"]["overall"]["pl"] + 0.5, 6)
    bad = tmp_path / "tampered.json"
    bad.write_text(json.dumps(data))
    res = CliRunner().invoke(app, ["leaderboard", "verify", str(bad)])
    assert res.exit_code == 1
    assert f"FAIL {bad}: 1 difference(s) after re-executing 549 episodes" in res.output
    assert "seen Overall PL: submitted" in res.output


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        (
            "rules",
            "no-such-rules",
            "cannot build the symbolic backend with rules 'no-such-rules': unknown rules",
        ),
        (
            "backend",
            "ai2thor",
            "was produced on the 'ai2thor' backend; verify re-executes on 'symbolic' only",
        ),
        ("data", {"sources_digest": "0" * 64}, "was produced from data with sources digest 0000"),
    ],
)
def test_rows_verify_cannot_re_execute(field: str, value: Any, message: str) -> None:
    data = _seen_only("votabench-random")
    if isinstance(value, dict):
        data["provenance"][field].update(value)
    else:
        data["provenance"][field] = value
    with pytest.raises(VerifyError, match=message):
        verify(Submission.model_validate(data))


def test_a_changed_rules_preset_is_a_difference() -> None:
    from votabench.leaderboard.submit import rule_flags

    data = _seen_only("votabench-random")
    flags = rule_flags("reference")
    assert flags is not None and flags["slice_requires_knife"] is False
    data["provenance"]["rule_flags"] = {**flags, "slice_requires_knife": True}
    diffs = verify(Submission.model_validate(data)).differences
    assert "rules 'reference': slice_requires_knife was True when the row was produced, is False now" in diffs


def test_retired_rule_flags_in_a_row_are_not_differences() -> None:
    # Rows produced while Rules still had object_list_order and remap_calls record them (as the committed
    # rows did until they were regenerated); neither ever changed a run, so whatever value a row records
    # for them, verify finds nothing.
    from votabench.leaderboard.submit import rule_flags
    from votabench.world.rules import FLAGS_RETIRED

    data = _seen_only("votabench-random")
    old = {"object_list_order": "sorted", "remap_calls": True}  # what such a row recorded
    assert set(old) == set(FLAGS_RETIRED) and not set(FLAGS_RETIRED) & set(rule_flags("reference") or {})
    recorded = {**data["provenance"]["rule_flags"], **old}
    for flags in (recorded, {**recorded, "remap_calls": False}):
        data["provenance"]["rule_flags"] = flags
        assert verify(Submission.model_validate(data)).differences == []
