"""Bookkeeping of benchmarks/method/run_method.py that needs no training: stage records and --seeds."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch", reason="the [hf] extra is not installed")

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "method" / "run_method.py"


@pytest.fixture(scope="module")
def rm():
    spec = importlib.util.spec_from_file_location("run_method", SCRIPT)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules["run_method"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_two_invocations_on_one_out_keep_each_others_records(rm, tmp_path: Path) -> None:
    preset = rm.load_preset("smoke")
    a = rm.Pipeline({**preset, "seeds": [0], "all_seeds": [0, 1]}, tmp_path, "smoke")
    b = rm.Pipeline({**preset, "seeds": [1], "all_seeds": [0, 1]}, tmp_path, "smoke")
    a.stage("s0/x", False, lambda: None, [["votabench", "x"]])
    b.stage("s1/x", False, lambda: None)  # b read stages.json before a wrote: the merge keeps a's record
    a.stage("s0/y", False, lambda: None)
    on_disk = json.loads((tmp_path / "stages.json").read_text())
    assert {k: v["status"] for k, v in on_disk.items()} == {"s0/x": "done", "s1/x": "done", "s0/y": "done"}
    assert on_disk["s0/x"]["commands"] == ["votabench x"]


def test_a_failed_stage_is_recorded_and_raised(rm, tmp_path: Path) -> None:
    p = rm.Pipeline(rm.load_preset("smoke"), tmp_path, "smoke")

    def boom() -> None:
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        p.stage("s0/sft", False, boom)
    rec = json.loads((tmp_path / "stages.json").read_text())["s0/sft"]
    assert rec["status"] == "failed" and "disk full" in rec["error"]


def test_seeds_outside_the_preset_are_refused(rm, tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit):
        rm.main(["--preset", "smoke", "--seeds", "7", "--out", str(tmp_path)])
    assert "the preset's seeds are [0]" in capsys.readouterr().err


def test_d2po_variants_name_lambda_and_state_share(rm, tmp_path: Path) -> None:
    preset = {**rm.load_preset("full-sweep")}
    p = rm.Pipeline(preset, tmp_path, "full-sweep")
    assert p.d2po_variants() == [
        ("d2po-l1", 1.0, None),
        ("d2po-l0.5", 0.5, None),
        ("d2po-l2", 2.0, None),
        ("d2po-l1-spb4", 1.0, 4),
    ]
    assert p.variant_note("d2po-l1-spb4") == "lambda 1, 4 state pairs per batch"
