"""Issue 21, item 9e, reproduced first: training data with a line that is not UTF-8, or an image part
whose ``text`` is a number, stopped the run with a traceback (the docs say bad rows are skipped and
counted); a fifo named ``*.jsonl`` hung ``train``, and the first SIGTERM did not end it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from votabench_d2po.data import DataError, load_rows

from votabench.runs.rundir_lock import LOCK_NAME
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


def _load_in_subprocess(path: Path) -> subprocess.CompletedProcess[str]:
    # In a subprocess, so that a hang is a failed test (the timeout), not a hung test session.
    code = (
        "import sys\nfrom votabench_d2po.data import DataError, load_rows\n"
        "try:\n    load_rows(sys.argv[1], 'pair')\nexcept DataError as e:\n    print(e)\n"
    )
    return subprocess.run(
        [sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120, check=False
    )


def test_a_fifo_named_jsonl_is_refused_not_read(tmp_path: Path) -> None:
    d = _data(tmp_path, json.dumps(_good(3)).encode())
    os.mkfifo(d / "more.jsonl")
    res = _load_in_subprocess(d)
    assert res.returncode == 0 and res.stdout.strip() == (
        f"{d / 'more.jsonl'} is a fifo, not a regular file; training data are *.jsonl files"
    ), res.stdout + res.stderr
    res = _load_in_subprocess(d / "more.jsonl")  # given itself as the data path
    assert "more.jsonl is a fifo, not a regular file" in res.stdout, res.stdout + res.stderr
    (d / "more.jsonl").unlink()
    (d / "folder.jsonl").mkdir()
    with pytest.raises(DataError, match=r"folder\.jsonl is a directory, not a regular file"):
        load_rows(d, "pair")


def _train(tiny_text: Path, data: Path, out: Path) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "votabench", "train", "sft", "--model", str(tiny_text)]
    cmd += ["--data", str(data), "--out", str(out), "--no-progress"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_train_on_a_fifo_fails_in_one_line(tiny_text: Path, tmp_path: Path) -> None:
    data = tmp_path / "pairs.jsonl"
    os.mkfifo(data)
    proc = _train(tiny_text, data, tmp_path / "out")
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 2 and "Traceback" not in err, err
    assert err.strip() == f"error: {data} is a fifo, not a regular file; training data are *.jsonl files"
    assert not (tmp_path / "out").exists()


def test_the_first_sigterm_ends_train_before_its_first_step(
    tiny_text: Path, text_data: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    proc = _train(tiny_text, text_data, out)
    # The lock is taken once the command handles signals; no sleep decides anything here.
    deadline = time.monotonic() + 600
    while not (out / LOCK_NAME).exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 130 and "Traceback" not in err, err
    # Before the first step: nothing saved, nothing left (or, were training already under way, a
    # checkpoint to resume from: the trainer's own stop, the same exit status).
    if "before the first training step" in err:
        assert err.strip().endswith("before the first training step; nothing was saved"), err
        assert not out.exists()
    else:
        assert "interrupted at step" in err and "saved" in err, err
