"""SR/PL on hand-made records, with expected values computed by hand."""

from __future__ import annotations

import pytest
from report_records import record

from votabench.data.models import LABEL_ORDER
from votabench.scoring.metrics import (
    as_record,
    counts_line,
    episode_gc,
    episode_pl,
    episode_plw_gc,
    markdown_table,
    path_length,
    rich_table,
    summarize,
    table_columns,
)


def rec(eid, task_type, success, steps, l_star, error=None, **extra):
    return record(
        steps, success, episode_id=eid, task_type=task_type, expert_length=l_star, error=error, **extra
    )


PICK = "pick_and_place_simple"
HEAT = "pick_heat_then_place_in_recep"

RECORDS = [
    # success, L = 2 (done not counted), L* = 2 -> 1
    rec("a", PICK, True, ["find apple", "pick up apple", "done"], 2),
    # success, L = 4 (one invalid "" counts), L* = 2 -> 0.5
    rec("b", PICK, True, ["find apple", "", "find apple", "pick up apple", "done"], 2),
    # failure -> 0
    rec("c", PICK, False, ["find apple"], 2),
    # heat success, L = 5, L* = 4 -> 0.8
    rec("d", HEAT, True, ["s1", "s2", "s3", "s4", "s5"], 4),
    # heat crashed -> failure, in the denominator
    rec("e", HEAT, False, [], 4, error="RuntimeError: boom"),
]


def test_summary_hand_computed():
    s = summarize(RECORDS)
    assert s["n_episodes"] == 5
    assert s["n_success"] == 3
    assert s["sr"] == pytest.approx(60.0)
    assert s["pl"] == pytest.approx(100 * (1 + 0.5 + 0 + 0.8 + 0) / 5)  # 46.0
    assert s["n_invalid_outputs"] == 1
    assert s["n_crashed"] == 1
    pick = s["by_type"]["Pick & Place"]
    assert (pick["n"], pick["n_success"]) == (3, 2)
    assert pick["sr"] == pytest.approx(200 / 3)
    assert pick["pl"] == pytest.approx(50.0)
    heat = s["by_type"]["Heat & Place"]
    assert heat["sr"] == pytest.approx(50.0)
    assert heat["pl"] == pytest.approx(40.0)
    assert list(s["by_type"]) == list(LABEL_ORDER)
    assert s["by_type"]["Cool & Place"] == {
        "n": 0,
        "n_success": 0,
        "sr": None,
        "pl": None,
        "n_invalid_outputs": 0,
        "n_crashed": 0,
        "mean_steps": None,
        "sr_reference_compatible": None,
        "n_dropped_by_reference": 0,
        "gc": None,
        "plw_gc": None,
    }


def test_pl_is_full_credit_when_shorter_than_expert():
    assert episode_pl(as_record(rec("x", PICK, True, ["find apple", "done"], 3))) == 1.0
    assert episode_pl(as_record(rec("x", PICK, False, [], 3))) == 0.0


def test_recorded_L_wins_and_done_substring_rule():
    # the evaluator's rule is a case-sensitive substring test: "Done apple" is executed (and counts)
    r = rec("x", PICK, True, ["find apple", "Done apple"], 1)
    assert path_length(as_record(r)) == 2
    r2 = rec("x", PICK, True, ["find apple", "done apple"], 1)
    assert path_length(as_record(r2)) == 1
    r3 = as_record({**r2, "L": 7})
    assert path_length(r3) == 7
    assert episode_pl(r3) == pytest.approx(1 / 7)


def test_records_are_read_by_their_fields_and_old_versions_migrated():
    # L, L* and n_invalid are the record's own fields: names nothing writes are not guessed at
    r = rec("x", PICK, True, ["find apple", "done"], 2)
    aliased = {**r, "num_steps": 9, "path_length": 9, "L_star": 1, "n_invalid_outputs": 5}
    assert summarize([aliased]) == summarize([r])
    # a version-1 record (before error_kind) goes through the loader's migration; a newer one is refused
    assert summarize([{**r, "schema_version": 1}]) == summarize([r])
    with pytest.raises(ValueError, match="newer than this votabench"):
        summarize([{**r, "schema_version": 99}])
    with pytest.raises(ValueError):  # not an episode record at all
        summarize([{"episode_id": "x", "success": True}])


def test_missing_expert_length_and_duplicates():
    objs = [
        rec("a", PICK, True, ["s1", "s2", "s3", "s4"], 2),  # 0.5
        rec("t", PICK, True, ["s1"], None),  # no L*: in SR, not in PL
        rec("a", PICK, True, ["s1", "s2"], 2),  # resumed duplicate: the last one counts -> 1
    ]
    s = summarize(objs)
    assert s["n_episodes"] == 2
    assert s["n_duplicate_records"] == 1
    assert s["n_without_expert_length"] == 1
    assert s["sr"] == 100.0
    assert s["pl"] == pytest.approx(100.0)


def test_empty_run():
    s = summarize([])
    assert s["n_episodes"] == 0 and s["sr"] is None and s["pl"] is None


def test_markdown_layout():
    md = markdown_table([("SFT", summarize(RECORDS))], first_header="Method")
    header, _sep, row = md.strip().splitlines()
    cols = [c.strip() for c in header.strip("|").split("|")]
    assert cols == ["Method", *table_columns()]
    assert cols[1:3] == ["Examine&Light SR", "Examine&Light PL"]
    assert cols[-2:] == ["Overall SR", "Overall PL"]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[0] == "SFT"
    assert cells[1] == "–"  # no Examine & Light episodes
    assert cells[3:5] == ["66.67", "50.00"]  # Pick & Place
    assert cells[-2:] == ["60.00", "46.00"]


def test_rich_table_renders():
    from rich.console import Console

    console = Console(width=200, record=True)
    console.print(rich_table(summarize(RECORDS), name="random"))
    text = console.export_text()
    assert "Examine&Light" in text and "Overall" in text and "46.00" in text and "random" in text


def test_pl_length_outputs_counts_done_too():
    r = rec("a", PICK, True, ["find apple", "pick up apple", "done"], 2)
    assert summarize([r])["pl"] == pytest.approx(100.0)
    assert summarize([r], pl_length="outputs")["pl"] == pytest.approx(100 * 2 / 3)
    with pytest.raises(ValueError, match="pl_length"):
        summarize([], pl_length="steps")


def test_reference_compatible_sr_leaves_out_what_the_reference_drops():
    recs = [
        *RECORDS,
        # first step invalid / parser crash: failures for us, not in the reference's results at all
        rec("f", PICK, False, [""], 2, end_reason="first_step_invalid", dropped_by_reference=True),
        rec("g", HEAT, False, ["find apple"], 4, dropped_by_reference=True),
        rec("h", HEAT, True, ["find apple", "done"], 4, dropped_by_reference=True),  # regen made it
    ]
    s = summarize(recs)
    assert (s["n_episodes"], s["n_success"]) == (8, 4)
    assert s["sr"] == pytest.approx(50.0)  # the project's SR: every episode in the denominator
    assert s["n_dropped_by_reference"] == 3
    assert s["sr_reference_compatible"] == pytest.approx(60.0)  # 3 of the 5 the reference keeps
    heat = s["by_type"]["Heat & Place"]
    assert heat["n_dropped_by_reference"] == 2 and heat["sr_reference_compatible"] == pytest.approx(50.0)
    line = counts_line(s)
    assert (
        "3 episodes the reference evaluator would leave out of its results; SR over the other 5: 60.00"
        in line
    )
    assert "reference-compatible" not in line and "over the other 0" not in line
    one = summarize([*RECORDS[:2], rec("f", PICK, False, [""], 2, dropped_by_reference=True)])
    assert "1 episode the reference evaluator would leave out of its results; SR over the other 2:" in (
        counts_line(one)
    )
    every = summarize([rec(x, PICK, False, [""], 2, dropped_by_reference=True) for x in "fg"])
    assert every["sr_reference_compatible"] is None
    assert counts_line(every).endswith(
        "all 2 episodes would be left out of the reference evaluator's results (no SR to compare)"
    )
    plain = summarize(RECORDS)  # nothing dropped: the two SRs agree and the counts line says nothing more
    assert plain["sr_reference_compatible"] == plain["sr"] and "reference" not in counts_line(plain)


# ------------------------------------------------------------------------------------ GC and PLW-GC
def gc_rec(eid, task_type, success, steps, l_star, met, total, **extra):
    return rec(
        eid, task_type, success, steps, l_star, goal_conditions_met=met, goal_conditions_total=total, **extra
    )


GC_RECORDS = [
    # success, all 1 met, L = 2, L* = 2: GC 1, PLW-GC 1
    gc_rec("a", PICK, True, ["find apple", "pick up apple", "done"], 2, 1, 1),
    # failed, 0/1: GC 0
    gc_rec("c", PICK, False, ["find apple", "done"], 2, 0, 1),
    # heat failed with 2 of 3 met, L = 8, L* = 4: GC 2/3, PLW-GC 2/3 · 4/8 = 1/3
    gc_rec("d", HEAT, False, ["s"] * 8 + ["done"], 4, 2, 3),
    # heat success with 4/4 (sliced), L = 5, L* = 4: GC 1, PLW-GC 0.8
    gc_rec("e", HEAT, True, ["s1", "s2", "s3", "s4", "s5", "done"], 4, 4, 4),
]


def test_gc_and_plw_gc_hand_computed():
    s = summarize(GC_RECORDS)
    assert s["sr"] == pytest.approx(50.0)
    assert s["gc"] == pytest.approx(100 * (1 + 0 + 2 / 3 + 1) / 4)
    assert s["plw_gc"] == pytest.approx(100 * (1 + 0 + 1 / 3 + 0.8) / 4)
    heat = s["by_type"]["Heat & Place"]
    assert heat["gc"] == pytest.approx(100 * (2 / 3 + 1) / 2)
    assert heat["plw_gc"] == pytest.approx(100 * (1 / 3 + 0.8) / 2)
    assert s["by_type"]["Pick & Place"]["gc"] == pytest.approx(50.0)
    assert s["by_type"]["Cool & Place"]["gc"] is None  # no episode of the type
    assert s["n_without_goal_conditions"] == 0
    # an SR-0 run shows its progress in GC
    failed = summarize([r for r in GC_RECORDS if not r["success"]])
    assert failed["sr"] == 0.0 and failed["gc"] == pytest.approx(100 / 3)


def test_plw_gc_of_a_success_is_its_pl_weight():
    for r in GC_RECORDS:
        if r["success"]:
            got = as_record(r)
            assert episode_plw_gc(got) == pytest.approx(episode_pl(got))


def test_records_without_condition_counts_have_no_gc_not_zero():
    old = summarize(RECORDS)  # records of a votabench that did not count conditions
    assert old["gc"] is None and old["plw_gc"] is None
    assert old["n_without_goal_conditions"] == len(RECORDS)
    assert all(t["gc"] is None for t in old["by_type"].values())
    assert episode_gc(as_record(RECORDS[0])) is None
    # A resumed run across versions: GC over the episodes that have counts, and the counts line says so.
    mixed = summarize([*GC_RECORDS, rec("z", PICK, False, ["done"], 2)])
    assert mixed["gc"] == pytest.approx(100 * (1 + 0 + 2 / 3 + 1) / 4)
    assert mixed["sr"] == pytest.approx(40.0)  # SR still counts every episode
    assert mixed["n_without_goal_conditions"] == 1
    assert "1 without goal-condition counts (left out of GC" in counts_line(mixed)
    assert "goal-condition" not in counts_line(old)  # no GC at all: nothing to explain


def test_plw_gc_needs_an_expert_length():
    r = as_record(gc_rec("t", PICK, False, ["find apple", "done"], None, 1, 2))
    assert episode_gc(r) == 0.5 and episode_plw_gc(r) is None


def test_goal_counts_are_checked_when_read():
    with pytest.raises(ValueError, match="exceeds goal_conditions_total"):
        as_record(gc_rec("x", PICK, False, ["done"], 2, 3, 2))
    with pytest.raises(ValueError, match="both or neither"):
        as_record(rec("x", PICK, False, ["done"], 2, goal_conditions_met=1))


def test_tables_show_gc_where_a_run_has_it():
    md = markdown_table([("new", summarize(GC_RECORDS))], first_header="Method")
    cols = [c.strip() for c in md.splitlines()[0].strip("|").split("|")]
    assert cols == ["Method", *table_columns(("SR", "PL", "GC", "PLW-GC"))]
    assert cols[-4:] == ["Overall SR", "Overall PL", "Overall GC", "Overall PLW-GC"]
    cells = [c.strip() for c in md.splitlines()[2].strip("|").split("|")]
    assert cells[-4:] == ["50.00", "45.00", "66.67", "53.33"]
    # an old run beside it: its GC cells are empty, not 0
    both = markdown_table([("new", summarize(GC_RECORDS)), ("old", summarize(RECORDS))])
    assert both.splitlines()[3].endswith("| 60.00 | 46.00 | – | – |")
    # only old runs: the paper's SR/PL layout, as before
    assert markdown_table([("old", summarize(RECORDS))]).splitlines()[0].endswith("| Overall PL |")
    assert markdown_table(summarize(GC_RECORDS), measures=("SR", "PL")).count("GC") == 0
    with pytest.raises(ValueError, match="unknown measures"):
        markdown_table(summarize(GC_RECORDS), measures=("SR", "SPL"))
    from rich.console import Console

    for width in (100, 300):  # one row per type, or the paper's layout
        console = Console(width=width, record=True)
        console.print(rich_table(summarize(GC_RECORDS), name="new"))
        text = console.export_text()
        assert "PLW-GC" in text and "66.67" in text and "53.33" in text
