"""The loop rules of the reference evaluator, on the real symbolic backend (its episode loop)."""

from __future__ import annotations

import pytest

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.loop.session import MAX_OUTPUTS, EpisodeSession
from votabench.policies.base import PolicyOutput


@pytest.fixture(scope="module")
def episode():
    # A short Pick & Place episode whose goal does not hold at the start (so that `done` early fails).
    b = SymbolicBackend()
    for e in load_episodes("seen"):
        if e.type_label == "Pick & Place":
            b.reset(e, 0)
            if not b.goal_satisfied():
                return e
    raise AssertionError("no Pick & Place episode starts unsolved")


def new_session(episode, rules="reference"):
    s = EpisodeSession(SymbolicBackend(rules=rules), episode, seed=0, rules=rules)
    s.reset()
    return s


def test_upstream_plan_then_done_succeeds_and_L_excludes_done(episode):
    s = new_session(episode)
    for step in episode.expert_plan:
        r = s.step(step)
        assert r.record.kind == "executed" and r.record.counted
        assert r.record.feedback in ("success ", f"failed because {r.record.message}")
    r = s.step("done")
    assert r.finished and s.end_reason == "done"
    assert r.record.kind == "done" and not r.record.counted
    assert s.success
    assert len(episode.expert_plan) == s.L and s.n_outputs == len(episode.expert_plan) + 1
    rec = s.record()
    assert rec.success and rec.expert_length == rec.L and rec.end_reason == "done"


def test_done_is_a_substring_test_and_is_never_executed(episode):
    s = new_session(episode)
    s.step(episode.expert_plan[0])
    before = s.backend.describe()
    r = s.step("done apple")  # what "Action: Done / Object: apple" parses to
    assert r.finished and r.record.kind == "done"
    assert s.backend.describe() == before
    assert not s.success  # the goal is checked on the final state


def test_limit_is_25_outputs_counting_invalid_ones(episode):
    s = new_session(episode)
    s.step(f"find {s.object_words[0]}")
    for _ in range(MAX_OUTPUTS - 2):
        s.step("fly to the moon")
    assert not s.finished
    r = s.step("")
    assert r.finished and s.end_reason == "step_limit"
    assert s.n_outputs == MAX_OUTPUTS and s.L == MAX_OUTPUTS
    assert s.n_invalid == MAX_OUTPUTS - 1
    with pytest.raises(RuntimeError, match="already ended"):
        s.step("done")


def test_invalid_output_repeats_the_previous_feedback(episode):
    s = new_session(episode)
    first = s.step(episode.expert_plan[0]).record
    bad = s.step("juggle the apple").record
    assert bad.kind == "invalid" and not bad.success
    assert bad.feedback == first.feedback  # stale, as the reference's swallowed exception leaves it
    assert bad.message  # but the record keeps the clear reason
    assert s.history[-1].feedback == first.feedback


def test_exception_feedback_error_rule_shows_the_failure(episode):
    s = new_session(episode, rules="reference:exception_feedback=error")
    s.step(episode.expert_plan[0])
    bad = s.step("juggle the apple").record
    assert bad.feedback.startswith("failed because ")


def test_invalid_first_output_fails_the_episode_and_is_recorded(episode):
    s = new_session(episode)
    r = s.step(PolicyOutput(step="", error="connection refused"))
    assert r.finished and s.end_reason == "first_step_invalid"
    rec = s.record()
    assert not rec.success and rec.first_step_invalid and rec.dropped_by_reference
    assert rec.steps[0].policy_error == "connection refused"
    s2 = new_session(episode, rules="reference:first_step_exception=fail")
    s2.step("")
    assert not s2.record().dropped_by_reference and s2.record().first_step_invalid


def test_raw_responses_are_parsed(episode):
    s = new_session(episode)
    word = s.object_words[0]
    r = s.step(f"Reasoning: look around first.\nAction: find\nObject: {word}")
    assert r.record.step == f"find {word}" and r.record.kind == "executed"
    assert r.record.raw.startswith("Reasoning:")
    r = s.step("Reasoning: hmm\nAction: [teleport]\nObject: [nowhere]")
    assert r.record.kind == "invalid" and r.record.policy_error
    r = s.step(PolicyOutput(step="", raw="Action: done\nObject: None"))
    assert r.finished and r.record.kind == "done"


def test_non_text_outputs_are_invalid_not_crashes(episode):
    s = new_session(episode)
    s.step(episode.expert_plan[0])
    r = s.step(None)
    assert r.record.kind == "invalid" and "NoneType" in r.record.policy_error


# ------------------------------------------------------------------ the one feedback rule (issue 12.2)
def _result(outcome, message="", reason=""):
    from votabench.backends.base import Observation, StepResult

    return StepResult(outcome, message, Observation("goal", "", ("apple",), 1), reason=reason)


@pytest.mark.parametrize(
    "outcome, message, raised, previous, rules, expected",
    [
        ("success", "", False, "failed because X", "reference", "success "),
        ("failed", "Cannot find Apple", False, "success ", "reference", "failed because Cannot find Apple"),
        ("invalid", "Unsupported step 'jump'", True, "success ", "reference", "success "),  # stale
        ("raised", "No closest SinkBasin found!", True, "failed because Y", "reference", "failed because Y"),
        ("invalid", "Unsupported step 'jump'", True, "", "reference", ""),  # the first output: nothing yet
        (
            "invalid",
            "Unsupported step 'jump'",
            True,
            None,
            "reference",
            "failed because Unsupported step 'jump'",
        ),
        (
            "raised",
            "No closest SinkBasin found!",
            True,
            "success ",
            "reference:exception_feedback=error",
            "failed because No closest SinkBasin found!",
        ),
        ("success", "", True, None, "reference:exception_feedback=error", "failed because why"),  # unusable
    ],
)
def test_step_feedback_is_the_one_feedback_rule(outcome, message, raised, previous, rules, expected):
    from votabench.loop.session import step_feedback
    from votabench.world.rules import Rules

    r = _result(outcome, message, reason="why")
    assert step_feedback(r, raised=raised, previous=previous, rules=Rules.resolve(rules)) == expected


def test_the_backend_gives_facts_and_the_session_the_feedback(episode):
    # The backend's own observation has no feedback; the session's has the rule's, stale included.
    s = new_session(episode)
    first = s.step(episode.expert_plan[0])
    raw = s.backend.step("jump")
    assert raw.outcome == "invalid" and raw.observation.feedback == ""
    bad = s.step("jump")
    assert bad.observation.feedback == bad.record.feedback == first.record.feedback == "success "
    assert bad.record.category == "invalid" and bad.record.message.startswith("Unsupported step")


def test_one_output_coercion_for_runner_and_session():
    from votabench.policies.base import coerce_output

    assert coerce_output("find apple") == PolicyOutput(step="find apple")
    assert "NoneType" in coerce_output(None).error and coerce_output(None).step == ""
    out = coerce_output(PolicyOutput(step=7, raw="x"))  # type: ignore[arg-type]
    assert (out.step, out.raw, out.error) == ("", "x", "step is int, not str")
    out = coerce_output(PolicyOutput(step="find apple", meta="m", error=ValueError("e")))  # type: ignore[arg-type]
    assert (out.step, out.meta, out.error) == ("find apple", {}, "ValueError('e')")
    out = coerce_output(PolicyOutput(step="find apple", raw=b"x"))  # type: ignore[arg-type]
    assert (out.step, out.raw, out.error) == ("", None, "policy output's raw is bytes, not str")


def _state(s: EpisodeSession) -> tuple:
    """Everything a session is: its record, history, observation and the backend's world."""
    rec = s.record().model_dump(exclude={"timings"})
    return rec, list(s.history), s.observation, s.finished, s.backend.describe(), s.backend.snapshot()


@pytest.mark.parametrize(
    "output",
    ["find apple", " find apple", "Action: []", "", "done", PolicyOutput(step="x", error="broke")],
)
@pytest.mark.parametrize("at", [0, 1])
def test_try_step_is_step_without_committing(episode, output, at):
    s, committed = new_session(episode), new_session(episode)
    for step in episode.expert_plan[:at]:
        s.step(step)
        committed.step(step)
    before = _state(s)
    trial = s.try_step(output, probe=lambda outcome: s.backend.describe())
    assert _state(s) == before  # nothing was committed
    want = committed.step(output)
    assert trial.outcome.record == want.record and trial.outcome.observation == want.observation
    assert trial.outcome.finished == want.finished == trial.after.finished
    assert trial.probed == committed.backend.describe()  # the probe saw the state after the step
    s.restore(trial.after)  # going on from there is committing it
    assert _state(s) == _state(committed) and s.success == committed.success


def test_a_snapshot_stays_valid_and_restores_every_field(episode):
    s = new_session(episode)
    s.step(episode.expert_plan[0])
    snap, want = s.snapshot(), _state(s)
    for _ in range(2):  # the snapshot survives a restore and later steps
        s.step("fly to the moon")
        s.step("done")
        assert s.finished and s.end_reason == "done"
        s.restore(snap)
        assert _state(s) == want and not s.finished and s.n_outputs == 1
    first = new_session(episode)
    first.step("fly to the moon")  # the first output is invalid: the session ends it
    ended = first.snapshot()
    assert ended.finished and ended.end_reason == "first_step_invalid" and ended.success is False


def test_resolve_reads_outputs_as_step_does(episode):
    s = new_session(episode)
    assert s.resolve(" find apple").key == (" find apple", False, False)  # unstripped
    assert s.resolve(PolicyOutput(step="find apple", error="broke")).key == ("", True, False)
    assert s.resolve("Action: []").crash and s.resolve("Action: []").step == ""
    word = s.object_words[0]
    raw = s.resolve(PolicyOutput(step="", raw=f"Reasoning: go.\nAction: find\nObject: {word}"))
    assert raw.key == (f"find {word}", False, False) and raw.output.raw is not None
    assert s.n_outputs == 0  # nothing was applied
