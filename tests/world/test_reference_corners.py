"""Corners where the reference evaluator's code does something a tidier loop would not (SEMANTICS §B-C):
the observation after a raising step, the parser's crash on ``Action: []``, raw step texts, and the
backend and the session staying in step when something breaks mid-step."""

from __future__ import annotations

import pytest
from world_helpers import KITCHEN, layout_dict, make_episode

from votabench.backends.symbolic import SymbolicBackend
from votabench.loop.env import VoTaBenchEnv
from votabench.loop.session import EpisodeSession
from votabench.policies.base import PolicyOutput
from votabench.policies.parsing import RetryFlow, parse_response, reference_parser_crashes
from votabench.scoring.metrics import summarize

BATHROOM = [
    ("tub", "BathtubBasin", "static"),
    ("faucet", "Faucet", "static@tub"),
    ("counter", "CounterTop", "static"),
    ("apple", "Apple", "in:counter"),
]


def session_for(objects, rules="reference", observation="text") -> EpisodeSession:
    d, _ = layout_dict(*objects)
    s = EpisodeSession(
        SymbolicBackend(rules=rules, observation=observation, layout=d), make_episode(), rules=rules
    )
    s.reset()
    return s


# ------------------------------------------------------------------------------------- (b) observation
def test_after_a_raising_step_the_feedback_is_stale_but_the_observation_is_current() -> None:
    s = session_for(BATHROOM, observation="both")
    before = s.step("find a bathtub")
    assert "The faucet is off" in before.observation.visible_text
    # ALFRED turns the faucet on, then raises: no sink basin is visible from a bathtub.
    r = s.step("turn on the faucet")
    assert r.record.message == "No closest SinkBasin found!" and not r.record.success
    assert r.record.feedback == r.observation.feedback == "success "  # the previous step's result
    assert "The faucet is on" in r.observation.visible_text  # what the reference's next frame shows
    assert r.observation.image.tobytes() != before.observation.image.tobytes()
    assert r.observation.step_index == 2

    strict = session_for(BATHROOM, rules="reference:exception_feedback=error")
    strict.step("find a bathtub")
    r = strict.step("turn on the faucet")
    assert r.record.feedback == "failed because No closest SinkBasin found!"
    assert "The faucet is on" in r.observation.visible_text


def test_an_invalid_step_shows_the_current_state_too() -> None:
    s = session_for(KITCHEN)
    first = s.step("find an apple")
    r = s.step("juggle the apple")
    assert r.record.kind == "invalid" and r.record.feedback == first.record.feedback
    assert r.observation.visible_text == s.backend.describe()


# ---------------------------------------------------------------------------------- (c) Action: []
@pytest.mark.parametrize(
    "text, crashes",
    [
        ("Reasoning: x\nAction: []\nObject: apple", True),
        ("Action: find\nObject: []", True),
        ("Action:\n[]\nObject: apple", True),  # \s* crosses the newline
        (None, True),  # a null answer: re.search(pattern, None)
        ("Action: [ ]\nObject: apple", False),  # group 1 is " ": stripped to "", no crash
        ("Action: []x\nObject: apple", False),  # the bracket branch needs a line end after "]"
        ("Action: [find]\nObject: [apple]", False),
        ("no fields at all", False),
        ("", False),
    ],
)
def test_which_answers_crash_the_reference_parser(text, crashes) -> None:
    assert reference_parser_crashes(text) is crashes
    assert parse_response(text, ["apple"]).reference_crash is crashes


def test_empty_brackets_regen_by_default_and_the_episode_is_marked_dropped() -> None:
    s = session_for(KITCHEN)
    s.step("find an apple")
    r = s.step("Reasoning: hmm\nAction: []\nObject: apple")
    assert r.record.kind == "invalid" and not r.finished  # today's rule: a missing value, go on
    s.step("pick up the apple")
    s.step("done")
    rec = s.record()
    assert rec.end_reason == "done" and rec.dropped_by_reference and not rec.first_step_invalid
    summary = summarize([rec.model_dump()])
    assert summary["n_dropped_by_reference"] == 1 and summary["sr_reference_compatible"] is None


def test_empty_brackets_drop_ends_the_episode_as_the_reference_does() -> None:
    s = session_for(KITCHEN, rules="reference:empty_brackets=drop")
    s.step("find an apple")
    r = s.step("Reasoning: hmm\nAction: []\nObject: apple")
    assert r.finished and s.end_reason == "parser_crash"
    assert r.record.kind == "invalid" and not r.record.counted and "drops the episode" in r.record.message
    rec = s.record()
    assert not rec.success and rec.dropped_by_reference and rec.n_outputs == 2 and rec.L == 1
    assert s.backend.state.n_steps == 1  # nothing was executed for the crashing answer


def test_a_policy_reports_a_crash_in_its_own_follow_ups() -> None:
    # The openai and hf policies parse answers themselves (RetryFlow) and say so in their meta.
    flow = RetryFlow("Action: []\nObject: apple", ["apple"], retries=2)
    assert flow.pending is not None  # the regen follow-up, as before
    flow.feed("Action: find\nObject: apple")
    assert flow.parsed.step == "find apple" and flow.meta()["reference_parser_crash"] is True
    assert "reference_parser_crash" not in RetryFlow("Action: find\nObject: apple", ["apple"]).meta()

    out = PolicyOutput(step="find apple", raw="Action: []\nObject: apple", meta=flow.meta())
    regen = session_for(KITCHEN)
    assert regen.step(out).record.kind == "executed" and regen.record().dropped_by_reference
    drop = session_for(KITCHEN, rules="reference:empty_brackets=drop")
    r = drop.step(out)
    assert r.finished and drop.end_reason == "parser_crash" and drop.backend.state.n_steps == 0


# -------------------------------------------------------------------------------- (d) raw step text
def test_step_texts_are_dispatched_raw_as_the_reference_does() -> None:
    s = session_for(KITCHEN)
    assert s.step("find apple ").record.success  # capwords drops the trailing space
    lead = s.step(" find apple").record  # no prefix matches: the reference's assert fires
    assert lead.kind == "invalid" and lead.step == " find apple" and "Unsupported step" in lead.message
    assert lead.feedback == "success "  # stale
    empty = s.step("find ").record  # a find of the object named "": no such object, no exception
    assert empty.kind == "executed" and empty.feedback == "failed because Cannot find "
    assert s.backend.state.cur_receptacle == ""

    first = session_for(KITCHEN)
    assert first.step(" find apple").finished and first.end_reason == "first_step_invalid"


# ------------------------------------------------------------------------------------ step counts
def test_a_step_that_breaks_mid_way_leaves_backend_and_session_in_step(monkeypatch) -> None:
    import votabench.world.render as render

    s = session_for(KITCHEN, observation="image")
    s.step("find an apple")
    before = s.backend.layout_dict()

    def broken(*args, **kwargs):
        raise MemoryError("renderer out of memory")

    monkeypatch.setattr(render, "render_observation", broken)
    with pytest.raises(MemoryError):
        s.step("pick up the apple")
    assert s.backend.state.n_steps == s.n_outputs == 1
    assert s.backend.layout_dict() == before  # the pick up was undone with the step count
    monkeypatch.undo()
    assert s.step("pick up the apple").record.success and s.backend.state.n_steps == s.n_outputs == 2


def test_a_bug_in_a_skill_does_not_count_a_step(monkeypatch) -> None:
    import votabench.backends.symbolic as symbolic

    s = session_for(KITCHEN)  # text observations: the counters are restored, no snapshot taken
    s.step("find an apple")
    last = s.backend.state.last_success
    monkeypatch.setattr(symbolic, "execute", lambda state, text: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        s.step("pick up the apple")
    assert s.backend.state.n_steps == s.n_outputs == 1 and s.backend.state.last_success is last is True


def test_a_non_text_raw_answer_is_the_policys_error_not_a_crash_after_the_step() -> None:
    # The one coercion rule (votabench.policies.base.coerce_output), as the runner applies it too.
    s = session_for(KITCHEN)
    r = s.step(PolicyOutput(step="find apple", raw=123, error=None))  # type: ignore[arg-type]
    assert r.record.kind == "invalid" and r.record.policy_error == "policy output's raw is int, not str"
    assert r.record.raw is None and s.backend.state.n_steps == s.n_outputs == 1


def test_gym_env_keeps_the_counts_equal_when_a_step_raises(monkeypatch) -> None:
    from votabench.data import load_episodes

    env = VoTaBenchEnv(split="seen", observation="image")
    env.reset(seed=0, options={"episode": load_episodes("seen")[0].id})
    env.step("find " + "counter top " * 340)  # a 4,000-character step renders at once
    import votabench.world.render as render

    monkeypatch.setattr(render, "render_observation", lambda *a, **k: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        env.step("find a fridge")
    assert env.backend.state.n_steps == env.session.n_outputs == 1
