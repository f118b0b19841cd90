"""SR/PL on hand-made records, with expected values computed by hand."""

from __future__ import annotations

import pytest
from report_records import record

from votabench.data.models import LABEL_ORDER
from votabench.scoring.metrics import (
    as_record,
    counts_line,
    episode_pl,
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
