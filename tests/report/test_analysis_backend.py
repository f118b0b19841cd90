"""Error categories of failing step sequences executed on the real symbolic backend (through the session)."""

from __future__ import annotations

import pytest

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.loop.session import EpisodeSession
from votabench.scoring.analysis import AFFORDANCE, DEPENDENCY, INEFFICIENT, OTHER, analyze, classify_episode


@pytest.fixture(scope="module")
def episode():
    # "Place a cooked potato slice in the sink" (FloorPlan13): fridge, microwave, butter knife, potato
    return load_episodes("seen")[0]


def run(episode, steps):
    s = EpisodeSession(SymbolicBackend(), episode, 0)
    s.reset()
    for t in steps:
        if s.step(t).finished:
            break
    return s.record()


def kinds(record):
    return [(e.step, e.category) for e in classify_episode(record).errors if e.index >= 0]


def test_dependency(episode):
    rec = run(
        episode,
        [
            "find butter knife",
            "pick up potato",
            "put down potato",
            "find fridge",
            "turn on microwave",
            "find microwave",
            "open microwave",
            "turn on microwave",
            "done",
        ],
    )
    assert not rec.success
    assert kinds(rec) == [
        ("pick up potato", DEPENDENCY),  # inside the closed fridge, and not found
        ("put down potato", DEPENDENCY),  # empty hand
        ("turn on microwave", DEPENDENCY),  # not at the microwave
        ("turn on microwave", DEPENDENCY),  # its door is open
    ]
    reasons = [e.reason for e in classify_episode(rec).errors]
    # The backend records its own reasons (it saw the true state); the analysis reports them verbatim.
    assert [s.reason for s in rec.steps if not s.success and s.kind == "executed"] == reasons
    assert "closed fridge" in reasons[0] and "microwave is open" in reasons[3]


def test_affordance(episode):
    rec = run(
        episode,
        ["find spaceship", "find fridge", "pick up fridge", "open potato", "slice mug", "wash apple", "done"],
    )
    assert kinds(rec) == [
        ("find spaceship", AFFORDANCE),  # not in the scene
        ("pick up fridge", AFFORDANCE),
        ("open potato", AFFORDANCE),
        ("slice mug", AFFORDANCE),
        ("wash apple", AFFORDANCE),  # not a skill
    ]


def test_inefficient_and_step_limit(episode):
    rec = run(
        episode,
        [
            "find fridge",
            "find fridge",
            "open fridge",
            "close fridge",
            *["pick up spoon", "pick up spoon"] * 11,
            "find sink",
        ],
    )
    assert rec.end_reason == "step_limit" and len(rec.steps) == 25
    res = classify_episode(rec)
    assert res.categories == {INEFFICIENT, DEPENDENCY} or res.categories == {
        INEFFICIENT,
        DEPENDENCY,
        AFFORDANCE,
    }
    got = kinds(rec)
    assert got[0] == ("find fridge", INEFFICIENT)
    assert got[1] == ("close fridge", INEFFICIENT)
    assert got[3] == ("pick up spoon", INEFFICIENT)  # the same failure again, nothing changed
    assert res.errors[-1].index == -1 and "step limit" in res.errors[-1].reason


def test_other_for_invalid_first_output_and_a_clean_but_wrong_plan(episode):
    rec = run(episode, ["", "find fridge", "done"])
    assert rec.end_reason == "first_step_invalid"
    assert kinds(rec)[0][1] == OTHER
    clean = run(episode, ["find fridge", "open fridge", "done"])
    res = classify_episode(clean)
    assert [e.category for e in res.errors] == [OTHER]
    assert res.errors[0].reason.startswith("done before the goal was met")


def test_expert_plans_have_no_errors():
    short = [e for e in load_episodes("seen")[:60] if (e.expert_length or 99) <= 25][:10]
    recs = [run(e, [*e.expert_plan, "done"]) for e in short]
    assert all(r.success for r in recs)
    assert [classify_episode(r).errors for r in recs] == [[] for _ in recs]
    assert analyze(recs)["n_failed"] == 0
