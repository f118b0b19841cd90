"""The cache of model calls and the token accounting of ``--policy hf`` (issue 22, items 2 and 3), on a
tiny VLM on CPU."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("torch", reason="the [hf] extra is not installed")
pytest.importorskip("transformers", reason="the [hf] extra is not installed")

from typer.testing import CliRunner

VOLATILE = {"latency_s", "cached", "policy_s", "timings", "generate_s"}


def _stable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _stable(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [_stable(v) for v in value]
    return value


def _eval(model: Path, out: Path, cache: Path) -> dict[str, Any]:
    from votabench.cli.main import app

    args = ["eval", "--policy", "hf", "--model", str(model), "--split", "seen", "--limit", "3",
            "--lanes", "3", "--observation", "image", "--prompt-mode", "sft", "--max-tokens", "8",
            "--cache", str(cache), "--no-progress", "--out", str(out)]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return {
        "records": [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()],
        "summary": json.loads((out / "summary.json").read_text()),
    }


def test_a_greedy_hf_rerun_is_answered_from_the_cache(fixed_vlm_path: Path, tmp_path: Path) -> None:
    a = _eval(fixed_vlm_path, tmp_path / "a", tmp_path / "cache")
    b = _eval(fixed_vlm_path, tmp_path / "b", tmp_path / "cache")
    assert _stable(a["records"]) == _stable(b["records"])
    assert a["summary"]["cache"]["hits"] == 0 and a["summary"]["cache"]["misses"] > 0
    assert b["summary"]["cache"]["misses"] == 0
    assert b["summary"]["cache"]["hits"] == a["summary"]["cache"]["misses"]
    usage = a["summary"]["usage"]  # the tokenizer's counts
    calls = [c for r in a["records"] for s in r["steps"] for c in s["policy_meta"]["calls"]]
    assert usage["n_calls"] == len(calls) and usage["n_calls_without_usage"] == 0
    assert usage["prompt_tokens"] == sum(c["prompt_tokens"] for c in calls) > 0
    assert 0 < usage["completion_tokens"] <= 8 * len(calls)
    assert b["summary"]["usage"]["total_tokens"] == usage["total_tokens"]
