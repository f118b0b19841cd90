"""The method experiment end to end at smoke size: every stage runs, and the outputs are produced.

It asserts what the pipeline makes (stages, rows, table, plot, verified submissions, resumability),
not which method wins: at this size every model is near random.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("transformers", reason="the [hf] extra is not installed")
pytest.importorskip("matplotlib", reason="the [plots] extra is not installed")

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "method" / "run_method.py"
METHODS = ("S", "sft-cont", "dpo", "d2po")


def _run(out: Path) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(
        [sys.executable, str(SCRIPT), "--preset", "smoke", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, f"run_method failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    out = tmp_path_factory.mktemp("method") / "smoke"
    return out, _run(out)


def test_every_stage_ran(smoke) -> None:
    out, _ = smoke
    preset = json.loads((SCRIPT.parent / "presets.json").read_text())["smoke"]
    stages = json.loads((out / "stages.json").read_text())
    expected = ["splits", "collect-sft", "pick-lambda", "aggregate"]
    for s in preset["seeds"]:
        keys = ["model", "sft", "collect-pref", "sft-cont", "dpo"] + [
            f"d2po-l{x:g}" for x in preset["lambdas"]
        ]
        keys += [f"d2po-l{preset['lambdas'][0]:g}-spb{n}" for n in preset.get("state_per_batch", [])]
        expected += [f"s{s}/{k}" for k in keys]
        expected += [f"s{s}/eval-dev/{k}" for k in ["S", "sft-cont", "dpo", *keys[5:]]]
        picked = stages["pick-lambda"]["key"]
        for split in ("seen", "unseen"):
            expected += [f"s{s}/eval-{split}/{k}" for k in ("S", "sft-cont", "dpo", picked)]
        expected += [f"s{s}/submit/{m}" for m in METHODS]
    missing = [k for k in expected if stages.get(k, {}).get("status") != "done"]
    assert not missing, missing
    assert all(stages[k]["commands"][0].startswith("votabench ") for k in expected if "commands" in stages[k])
    # The trained checkpoints load by path and the on-policy collection wrote pairs of both kinds.
    seed = preset["seeds"][0]
    for key in ("S", "sft-cont", "dpo", stages["pick-lambda"]["key"]):
        assert (out / f"seed{seed}" / key / "votabench_train.json").is_file()
    summary = json.loads((out / "data" / f"pref-seed{seed}" / "collect" / "summary.json").read_text())
    assert summary["n_action_pairs"] > 0 and summary["n_state_pairs"] > 0


def test_results_table_plot_and_submissions(smoke) -> None:
    out, _ = smoke
    res = json.loads((out / "results.json").read_text())
    preset = res["config"]
    rows = {(r["method"], r["seed"], r["split"]) for r in res["rows"]}
    assert rows == {(m, s, sp) for m in METHODS for s in preset["seeds"] for sp in ("dev", "seen", "unseen")}
    seen = next(r for r in res["rows"] if r["split"] == "seen")
    assert {"method", "seed", "split", "sr", "pl", "by_type"} <= set(seen) and seen["n"] == 549
    assert len(seen["by_type"]) == 6
    pairs = {(c["a"], c["b"]) for c in res["comparisons"]}
    assert {("d2po", "dpo"), ("dpo", "S")} <= pairs
    c = next(
        c for c in res["comparisons"] if c["split"] == "seen" and c["a"] == "d2po" and c["metric"] == "sr"
    )
    assert c["n_episodes"] == 549 and c["low"] <= c["diff"] <= c["high"]
    assert set(res["stage_times"]) >= {"collect-sft", "aggregate"}
    assert res["data"]["tokens_per_row"]["sft/sft.jsonl"]["mean"] > 0
    table = (out / "table.md").read_text()
    for part in ("## seen", "## unseen", "| D²PO |", "Paired bootstrap", "D²PO variants on the held-out"):
        assert part in table
    assert (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    subs = sorted((out / "submissions").glob("*.json"))
    assert len(subs) == len(METHODS) * len(preset["seeds"])
    r = subprocess.run(
        [sys.executable, "-m", "votabench", "leaderboard", "verify", *map(str, subs)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count("scores reproduced exactly") == len(subs)


def test_rerun_skips_finished_stages(smoke) -> None:
    out, _ = smoke
    before = json.loads((out / "results.json").read_text())
    r = _run(out)
    assert "[run ]" not in r.stdout and "[skip] s0/sft" in r.stdout
    after = json.loads((out / "results.json").read_text())
    assert after["rows"] == before["rows"]


def test_an_s_only_preset_trains_and_evaluates_s_alone(tmp_path: Path) -> None:
    """``"only_s": true`` (the s-scale probe): SFT data, S, and S's dev/seen/unseen evals, nothing else."""
    presets = json.loads((SCRIPT.parent / "presets.json").read_text())
    probe = {**presets["smoke"], "only_s": True}
    probe["eval"] = {**probe["eval"], "splits": {"seen": 12, "unseen": 12}}
    config = tmp_path / "presets.json"
    config.write_text(json.dumps({"probe": probe}))
    out = tmp_path / "probe"
    r = subprocess.run(
        [sys.executable, str(SCRIPT), "--preset", "probe", "--config", str(config), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    assert {(x["method"], x["split"], x["n"]) for x in res["rows"]} == {
        ("S", "dev", 4),
        ("S", "seen", 12),
        ("S", "unseen", 12),
    }
    stages = json.loads((out / "stages.json").read_text())
    assert {"collect-sft", "s0/sft", "s0/eval-seen/S"} <= set(stages)
    assert not [k for k in stages if "collect-pref" in k or "dpo" in k]
    # S sits where the full pipeline looks for it, so a full preset on the same --out reuses it.
    assert (out / "seed0" / "S" / "votabench_train.json").is_file()
