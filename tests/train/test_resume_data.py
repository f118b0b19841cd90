"""``train --resume`` refuses data replaced under the recorded path (issue 21, item 5).

Only the data's path was recorded, so rows swapped in place between a run and its resume were trained
on silently. The run file now records the data's content hash (rows and images) and a resume compares it.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner
from votabench_d2po.api import train
from votabench_d2po.config import ConfigError, preset
from votabench_d2po.data import DataError, data_digest

from votabench.cli.main import app

FAST = dict(batch_size=2, micro_batch_size=2, warmup_ratio=0.0, show_progress=False, learning_rate=1e-3)


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_resume_refuses_rows_replaced_in_place_and_takes_them_back(tiny_text, text_data, tmp_path):
    data = _copy(text_data, tmp_path / "data")
    out = tmp_path / "run"
    args = ["train", "d2po", "--model", str(tiny_text), "--data", str(data), "--out", str(out)]
    args += ["--max-steps", "2", "--batch-size", "4", "--micro-batch-size", "4", "--lr", "1e-3"]
    args += ["--save-steps", "1", "--no-progress"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    recorded = json.loads((out / "votabench_train.json").read_text())["config"]
    assert recorded["data_sha256"] == data_digest(data)

    rows = data / "action_pairs.jsonl"
    original = rows.read_bytes()
    rows.write_bytes(b"".join(original.splitlines(keepends=True)[:-1]))  # one row fewer, same path
    res = CliRunner().invoke(app, [*args, "--resume", "last"])
    assert res.exit_code != 0 and isinstance(res.exception, ConfigError), res.output
    msg = str(res.exception)
    assert msg.startswith(f"cannot resume {out}: the training data in {data.resolve()} changed since the run")
    assert "--overwrite" in msg and "\n" not in msg and "Traceback" not in res.output

    rows.write_bytes(original)  # the recorded data again: the resume goes on
    res = CliRunner().invoke(app, [*args, "--resume", "last"])
    assert res.exit_code == 0, res.output


def test_the_digest_covers_rows_and_images_not_where_they_are(tmp_path, vlm_data):
    data = _copy(vlm_data, tmp_path / "a")
    before = data_digest(data)
    assert data_digest(_copy(vlm_data, tmp_path / "b")) == before  # the content, not the folder's path
    os.utime(data / "action_pairs.jsonl", (1, 1))  # touched, not changed
    assert data_digest(data) == before
    image = next((data / "images").rglob("*.png"))
    image.write_bytes(image.read_bytes()[:-1] + b"\x00")  # one image replaced in place
    assert data_digest(data) != before


def test_a_run_file_without_a_data_digest_still_resumes(tiny_text, text_data, tmp_path):
    data = _copy(text_data, tmp_path / "data")
    out = tmp_path / "run"
    cfg = preset("sft").replace(max_steps=2, save_steps=1, **FAST)
    train("sft", tiny_text, data, out, cfg)
    run_file = out / "votabench_train.json"
    info = json.loads(run_file.read_text())
    del info["config"]["data_sha256"]  # as an older votabench wrote it
    run_file.write_text(json.dumps(info))
    (data / "sft.jsonl").write_bytes((data / "sft.jsonl").read_bytes() + b"\n")  # nothing to compare with
    assert not train("sft", tiny_text, data, out, cfg, resume=True).interrupted
    with pytest.raises(ConfigError, match="changed since the run started"):  # the resume recorded it
        (data / "sft.jsonl").write_bytes((data / "sft.jsonl").read_bytes() + b"\n")
        train("sft", tiny_text, data, out, cfg, resume=True)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs fifos")
def test_the_digest_never_opens_a_fifo(tmp_path, text_data):
    data = _copy(text_data, tmp_path / "data")
    os.mkfifo(data / "images")  # not a folder of images: left out, never opened
    assert len(data_digest(data)) == 64
    os.mkfifo(data / "zz.jsonl")  # opening it for reading would block: refused as the row reader does
    with pytest.raises(DataError, match="not a regular file"):
        data_digest(data)


def test_the_digest_streams_large_data_in_bounded_memory(tmp_path, text_data):
    import tracemalloc

    data = _copy(text_data, tmp_path / "data")
    (data / "images").mkdir()
    big = data / "images" / "big.png"
    with open(big, "wb") as fh:  # 64 MiB (sparse: cheap to make, read like any other file)
        fh.truncate(64 << 20)
    before = data_digest(data)
    tracemalloc.start()
    try:
        with open(big, "r+b") as fh:  # one byte of the 64 MiB changed, size and path the same
            fh.seek(40 << 20)
            fh.write(b"\x01")
        after = data_digest(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert after != before  # read again, to the last byte, not taken from a cache
    assert peak < 8 << 20, f"hashing 64 MiB held {peak / 2**20:.1f} MiB"  # a 1 MiB buffer, not the file
