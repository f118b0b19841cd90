"""Error categories on constructed failing step sequences (records with the reference's messages)."""

from __future__ import annotations

from report_records import record, step

from votabench.scoring.analysis import (
    AFFORDANCE,
    DEPENDENCY,
    INEFFICIENT,
    OTHER,
    analyze,
    classify_episode,
    markdown_error_table,
    parse_step,
)


def cats(rec):
    return [(e.index, e.category) for e in classify_episode(rec).errors]


def test_dependency_errors():
    rec = record(
        [
            step(
                "pick up apple", False, "Apple is not visible because it is in CounterTop"
            ),  # pick before find
            step("put down apple", False, "Robot is not holding any object"),  # empty hand
            step("find apple"),
            step("pick up apple"),
            step("find mug"),
            step("pick up mug", False, "Robot is currently holding Apple"),  # full hand
            step("open fridge", False, "Open action failed"),  # not at the fridge
            step("done"),
        ]
    )
    errs = classify_episode(rec).errors
    assert [(e.index, e.category) for e in errs] == [
        (0, DEPENDENCY),
        (1, DEPENDENCY),
        (5, DEPENDENCY),
        (6, DEPENDENCY),
    ]
    assert "before finding" in errs[0].reason and "empty hand" in errs[1].reason
    assert "holding Apple" in errs[2].reason


def test_affordance_errors():
    rec = record(
        [
            step("find spaceship", False, "Cannot find Spaceship"),  # existence
            step("find fridge"),
            step("pick up fridge", False, "Cannot find Fridge to pick up"),  # not pickupable
            step("open apple", False, "Cannot find Apple to open"),  # not openable
            step("slice mug", False, "Cannot find Mug to slice"),
            step("wash apple", False, "unsupported step"),  # not a skill
            step("done"),
        ]
    )
    assert cats(rec) == [(0, AFFORDANCE), (2, AFFORDANCE), (3, AFFORDANCE), (4, AFFORDANCE), (5, AFFORDANCE)]
    reasons = [e.reason for e in classify_episode(rec).errors]
    assert "no Spaceship in the scene" in reasons[0]
    assert "Fridge cannot be picked up" in reasons[1]


def test_put_down_on_non_receptacle_is_affordance_closed_safe_is_dependency():
    rec = record(
        [
            step("find apple"),
            step("pick up apple"),
            step("find vase"),
            step("put down apple", False, "Cannot find Vase"),
            step("find safe"),
            step("put down apple", False, "Cannot find Safe"),
            step("done"),
        ]
    )
    assert cats(rec) == [(3, AFFORDANCE), (5, DEPENDENCY)]


def test_inefficient_errors_and_step_limit():
    rec = record(
        [
            step("find apple"),
            step("find apple"),  # repeated, nothing changed
            step("find fridge"),
            step("open fridge"),
            step("close fridge"),  # undone right away
            step("pick up apple", False, "Robot is not holding any object"),  # dependency (not at the apple)
            step("pick up apple", False, "Robot is not holding any object"),  # repeated failure
            *[step("find mug"), step("find bowl")] * 9,  # 18 more: the second round on repeats
        ],
        end_reason="step_limit",
    )
    assert len(rec["steps"]) == 25
    res = classify_episode(rec)
    got = [(e.index, e.category) for e in res.errors]
    assert got[:4] == [(1, INEFFICIENT), (4, INEFFICIENT), (5, DEPENDENCY), (6, INEFFICIENT)]
    assert (-1, INEFFICIENT) in got and "step limit" in res.errors[-1].reason
    assert res.categories == {INEFFICIENT, DEPENDENCY}


def test_other_invalid_crash_and_premature_done():
    rec = record([step("", False, "", kind="invalid"), step("find apple"), step("done")])
    assert cats(rec) == [(0, OTHER)]
    crashed = record([step("find apple")], error="RuntimeError: policy exploded", end_reason="error")
    res = classify_episode(crashed)
    assert [e.category for e in res.errors] == [OTHER] and "crashed" in res.errors[0].reason
    clean = record(
        [step("find apple"), step("pick up apple"), step("done")], goal_failures=["Apple is not in a Fridge"]
    )
    res = classify_episode(clean)
    assert [e.category for e in res.errors] == [OTHER]
    assert res.errors[0].reason == "done before the goal was met: Apple is not in a Fridge"


def test_successful_episode_is_not_counted():
    ok = record([step("find apple"), step("find apple"), step("done")], success=True)
    a = analyze([ok, record([step("done")], episode_id="f")])
    assert a["n_failed"] == 1
    assert a["episodes_with"] == {"dependency": 0, "affordance": 0, "inefficient": 0, "other": 1}
    # the successful episode still has its inefficiency listed when classified on its own
    assert cats(ok) == [(1, INEFFICIENT)]


def test_table_counts_episodes_not_steps():
    many = record(
        [step("put down apple", False, "Robot is not holding any object")] * 1
        + [step("put down mug", False, "Robot is not holding any object")]
        + [step("done")],
        episode_id="a",
    )
    a = analyze([many, record([step("find cat", False, "Cannot find Cat"), step("done")], episode_id="b")])
    assert a["episodes_with"]["dependency"] == 1 and a["steps"]["dependency"] == 2
    assert a["episodes_with"]["affordance"] == 1
    assert a["by_type"]["Pick & Place"]["n_failed"] == 2
    md = markdown_error_table([("SFT", a), ("D2PO", a)])
    assert "| Dependency Error | 1 | 1 |" in md and "| Failed episodes | 2 | 2 |" in md


def test_parse_step():
    assert parse_step("pick up the apple") == ("pick up", "Apple")
    assert parse_step("find a counter top") == ("find", "CounterTop")
    assert parse_step("put down cd") == ("put down", "CD")
    assert parse_step("fly away") == (None, "fly away")


def test_backend_category_wins_when_recorded():
    s = step("open fridge", False, "Open action failed")
    rec = record([step("find apple"), {**s, "category": "redundant", "reason": "the Fridge is already open"}])
    errs = classify_episode(rec).errors
    assert (errs[0].category, errs[0].reason) == (INEFFICIENT, "the Fridge is already open")
    # without it the message rules decide: not at the fridge -> dependency
    assert classify_episode(record([step("find apple"), s])).errors[0].category == DEPENDENCY
