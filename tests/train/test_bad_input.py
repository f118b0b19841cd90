"""Issue 21, item 9e, reproduced first: training data with a line that is not UTF-8, or an image part
whose ``text`` is a number, stopped the run with a traceback (the docs say bad rows are skipped and
counted)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from votabench_d2po.data import DataError, load_rows

from votabench.runs.training_data import RowError, action_pair, check_row, message_text, user_turn


def _good(i: int) -> dict[str, object]:
    return action_pair(f"ep{i}", 1, user_turn(f"Goal: heat an apple {i}."), "Action: open\nObject: x", "no")


def _data(tmp_path: Path, bad: bytes) -> Path:
    d = tmp_path / "data"
    d.mkdir()
    lines = [json.dumps(_good(0)).encode(), bad, json.dumps(_good(1)).encode()]
    (d / "action_pairs.jsonl").write_bytes(b"\n".join(lines) + b"\n")
    return d


def test_a_line_that_is_not_utf8_is_skipped_and_counted(tmp_path: Path) -> None:
    d = _data(tmp_path, b'{"prompt": "\xff\xfe caf\xe9"}')
    rows, report = load_rows(d, "pair")
    assert len(rows) == 2 and report.read == 3
    assert report.skipped == {"not UTF-8 text": 1}
    assert report.examples == ["action_pairs.jsonl:2: not UTF-8 text"]
    with pytest.raises(DataError, match=r"action_pairs\.jsonl:2: not UTF-8 text"):
        load_rows(d, "pair", strict=True)


def test_an_image_part_whose_text_is_not_a_string_is_skipped_and_counted(tmp_path: Path) -> None:
    row = _good(2)
    row["prompt"][0]["content"].insert(0, {"type": "image", "text": 5})  # type: ignore[index]
    row["images"] = ["images/a.png"]
    with pytest.raises(RowError, match="'prompt'\\[0\\] has an image part whose 'text' is not a string"):
        check_row(row)
    assert message_text(row["prompt"]) == "Goal: heat an apple 2."  # type: ignore[arg-type]
    d = _data(tmp_path, json.dumps(row).encode())
    rows, report = load_rows(d, "pair")
    why = "'prompt'[0] has an image part whose 'text' is not a string"
    assert len(rows) == 2 and report.skipped == {why: 1}
