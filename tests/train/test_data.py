"""The data format: rows written by DataWriter, bad rows skipped and counted (or fatal), length rules."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from votabench_d2po.data import DataError, load_rows

from votabench.runs.training_data import (
    DataWriter,
    RowError,
    action_pair,
    check_row,
    sft_row,
    state_pair,
    user_turn,
)


def _good(i: int = 0, **kw) -> dict:
    return action_pair(
        f"ep{i}", 1, user_turn(f"Goal: heat an apple {i}."), "Action: open\nObject: fridge", "no", **kw
    )


def _write_lines(path: Path, rows: list) -> None:
    with open(path, "w") as fh:
        for r in rows:
            fh.write((r if isinstance(r, str) else json.dumps(r)) + "\n")


def test_writer_writes_the_three_files_and_rejects_bad_rows(tmp_path):
    from PIL import Image

    with DataWriter(tmp_path) as w:
        img = w.save_image(Image.new("RGB", (8, 8)), "a.png")
        p = user_turn("Goal: x", n_images=1)
        w.write(action_pair("e", 0, p, "good", "bad", images=[img], judge_score=4.5))
        w.write(state_pair("e", 0, p, "Next State: open", "Next State: closed", images=[img]))
        w.write(sft_row("e", 0, p, "good", images=[img]))
        with pytest.raises(RowError, match="identical"):
            w.write(action_pair("e", 0, p, "same", "same", images=[img]))
        with pytest.raises(RowError, match="image file not found"):
            w.write(action_pair("e", 0, p, "a", "b", images=["images/nope.png"]))
    assert sorted(f.name for f in tmp_path.glob("*.jsonl")) == [
        "action_pairs.jsonl",
        "sft.jsonl",
        "state_pairs.jsonl",
    ]
    rows, report = load_rows(tmp_path, "pair")
    assert report.kept == {"action": 1, "state": 1} and report.ignored_other_type == 1 and not report.skipped
    assert rows[0].data["judge_score"] == 4.5  # extra fields travel along
    # the rows are TRL's conversational preference format
    assert {"prompt", "chosen", "rejected", "images"} <= set(rows[0].data)
    assert rows[0].data["chosen"][0]["role"] == "assistant"


def test_bad_rows_are_skipped_and_counted_never_silently(tmp_path):
    missing_image = _good(5)
    missing_image["prompt"] = user_turn("Goal: y", n_images=1)
    missing_image["images"] = ["images/gone.png"]
    no_kind = _good(6)
    del no_kind["kind"]
    empty_rejected = _good(3)
    empty_rejected["rejected"][0]["content"][0]["text"] = "   "
    _write_lines(
        tmp_path / "pairs.jsonl",
        [
            _good(1),
            {k: v for k, v in _good(2).items() if k != "chosen"},
            empty_rejected,
            "{not json",
            missing_image,
            no_kind,
            _good(7),
        ],
    )
    rows, report = load_rows(tmp_path, "pair")
    assert len(rows) == 2 and report.read == 7 and report.n_skipped == 5
    assert report.skipped == {
        "preference row is missing 'chosen'": 1,
        "'rejected' is empty": 1,
        "invalid JSON (Expecting property name enclosed in double quotes)": 1,
        "image file not found": 1,
        "preference row is missing 'kind' ('action' or 'state')": 1,
    }
    assert report.examples[0].startswith("pairs.jsonl:2:")
    assert "skipped 5" in report.summary()
    with pytest.raises(DataError, match=r"pairs.jsonl:2: preference row is missing 'chosen'"):
        load_rows(tmp_path, "pair", strict=True)


def test_no_usable_rows_is_a_clear_error(tmp_path):
    _write_lines(tmp_path / "x.jsonl", ["[]", "{}"])
    with pytest.raises(DataError, match="no usable preference rows"):
        load_rows(tmp_path, "pair")
    with pytest.raises(DataError, match="data path not found"):
        load_rows(tmp_path / "missing", "pair")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=r"no \*\.jsonl"):
        load_rows(tmp_path / "empty", "pair")


def test_image_placeholders_must_match_paths():
    row = _good()
    row["images"] = ["a.png"]
    with pytest.raises(RowError, match="1 path"):
        check_row(row)


def test_too_long_rows_are_skipped_or_their_prompt_cut_on_the_left(tiny_text, tmp_path):
    from votabench_d2po.encoding import Encoder
    from votabench_hf.processing import load_processor

    long_history = "#Step: find apple (this action success) " * 40
    rows_in = [_good(0), action_pair("e", 1, user_turn(long_history), "Action: open", "Action: close")]
    _write_lines(tmp_path / "p.jsonl", rows_in)
    tok = load_processor(tiny_text, vision=False)
    rows, report = load_rows(tmp_path, "pair")
    short = Encoder(tok, vision=False, max_length=10_000).encode_pair(rows[0], 0)
    limit = len(short.prompt_ids) + max(len(short.chosen_ids), len(short.rejected_ids)) + 5

    exs = Encoder(tok, vision=False, max_length=limit).encode_all(rows, False, report)
    assert [e.source for e in exs] == ["p.jsonl:1"]
    assert report.skipped == {"too long": 1} and report.kept == {"action": 1}
    assert "max_length" in report.examples[0]

    rows, report = load_rows(tmp_path, "pair")
    exs = Encoder(tok, vision=False, max_length=limit, truncation="prompt_left").encode_all(
        rows, False, report
    )
    assert len(exs) == 2 and not report.skipped
    full = Encoder(tok, vision=False, max_length=10_000).encode_pair(rows[1], 1)
    cut = exs[1]
    assert len(cut.prompt_ids) + max(len(cut.chosen_ids), len(cut.rejected_ids)) <= limit
    assert cut.prompt_ids == full.prompt_ids[-len(cut.prompt_ids) :]  # the oldest tokens went
    assert cut.chosen_ids == full.chosen_ids  # answers are never cut
