"""Round two end to end at smoke size (preset ``round2-smoke``): every arm at every learning rate, the
dev picks, the templated-goal evaluations of the picked models, the outcomes file, the verdict, and a
rerun that redoes nothing.

It asserts what the pipeline makes, not which method wins: at this size every model is near random.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("transformers", reason="the [hf] extra is not installed")
pytest.importorskip("matplotlib", reason="the [plots] extra is not installed")

ROOT = Path(__file__).resolve().parents[2]
METHOD_DIR = ROOT / "benchmarks" / "method"
PRESET = json.loads((METHOD_DIR / "presets.json").read_text())["round2-smoke"]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    r = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, f"{args[0]} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("round2") / "r2"
    _run(str(METHOD_DIR / "run_method.py"), "--preset", "round2-smoke", "--out", str(out))
    return out


def _models() -> list[tuple[str, str, float | None]]:
    """(method, model key, lr) of S and of every arm at each of its learning rates."""
    out: list[tuple[str, str, float | None]] = [("S", "S", None)]
    for name, arm in PRESET["arms"].items():
        out += [(name, f"{name}-lr{lr:g}", lr) for lr in arm.get("lrs", PRESET["lrs"])]
    return out


def test_every_arm_and_lr_is_trained_and_evaluated_and_the_picks_get_templated_goals(run: Path) -> None:
    stages = json.loads((run / "stages.json").read_text())
    picks = stages["pick-lr"]["picks"]
    assert set(picks) == set(PRESET["arms"])
    expected = ["splits", "collect-sft", "pick-lr", "aggregate"]
    for s in PRESET["seeds"]:
        expected += [f"s{s}/{k}" for k in ("model", "sft", "collect-pref", "derive-chosen", "derive-shared")]
        for method, key, lr in _models():
            if method != "S":
                expected.append(f"s{s}/{key}")
            expected += [f"s{s}/eval-{split}/{key}" for split in ("dev", "seen", "unseen")]
            if method == "S" or picks[method]["lr"] == lr:
                expected += [f"s{s}/eval-{split}-template/{key}" for split in ("seen", "unseen")]
            else:  # only the picked models read templated goals
                assert f"s{s}/eval-seen-template/{key}" not in stages
    missing = [k for k in expected if stages.get(k, {}).get("status") != "done"]
    assert not missing, missing
    # One epoch per arm, sized from its own data: the trainer ran exactly the steps the stage recorded.
    for s in PRESET["seeds"]:
        for _method, key, _ in _models()[1:]:
            epoch = stages[f"s{s}/{key}"]["epoch"]
            run_file = json.loads((run / f"seed{s}" / key / "votabench_train.json").read_text())
            assert run_file["status"] == "finished"
            assert run_file["config"]["options"]["max_steps"] == epoch["max_steps"] >= 1, key
            assert run_file["global_step"] == epoch["max_steps"], key
    # The templated runs really read other goal wording; the human runs did not.
    cfg = json.loads((run / "seed0" / "runs" / "S-seen-template" / "manifest.json").read_text())["config"]
    assert cfg["goal_wording"] == "template"
    cfg = json.loads((run / "seed0" / "runs" / "S-seen" / "manifest.json").read_text())["config"]
    assert cfg["goal_wording"] == "human"


def test_results_rows_outcomes_and_the_verdict_agree_with_the_recompute_command(run: Path) -> None:
    result = json.loads((run / "results.json").read_text())
    for row in result["rows"]:
        assert {"method", "seed", "split", "sr", "pl", "lr", "by_type"} <= set(row)
    n_eval = {(r["method"], r["lr"], r["seed"], r["split"]): r["n"] for r in result["rows"]}
    outcomes = [json.loads(line) for line in (run / "outcomes.jsonl").read_text().splitlines()]
    counts: dict[tuple, int] = {}
    for o in outcomes:
        counts[(o["method"], o["lr"], o["seed"], o["split"])] = (
            counts.get((o["method"], o["lr"], o["seed"], o["split"]), 0) + 1
        )
    assert counts == n_eval  # every evaluated episode has its outcome line, nothing more
    v = result["verdict"]
    assert v["computed"] and v["verdict"] in ("holds here", "does not hold here")
    assert v["picks"] == {m: result["dev_picks"][m]["lr"] for m in ("d2po", "dpo", "sft-cont")}
    # The committed-outcomes command gives the verdict's numbers from outcomes.jsonl alone.
    r = _run(
        str(METHOD_DIR / "recompute_intervals.py"), str(run / "outcomes.jsonl"), "--json",
        "--resamples", str(PRESET["bootstrap"]["n"]),
    )  # fmt: skip
    rows = json.loads(r.stdout)["rows"]
    for comparator in ("dpo", "sft-cont"):
        got = v["intervals"][comparator]
        same = [x for x in rows if x["split"] == "seen+unseen" and x["metric"] == "sr"
                and x["b"].startswith({"dpo": "DPO", "sft-cont": "SFT-continued"}[comparator])]  # fmt: skip
        assert len(same) == 1
        assert (same[0]["diff"], same[0]["lo"], same[0]["hi"]) == (got["diff"], got["lo"], got["hi"])
    assert (run / "table.md").read_text().count("## Verdict") == 1 and (run / "curves.png").stat().st_size
    # The verdict from the primary arms alone, before the other arms are done, is the aggregate's.
    pub = run / "published-verdict"
    _run(str(METHOD_DIR / "run_method.py"), "--preset", "round2-smoke", "--out", str(run), "--verdict-only",
         "--publish", str(pub))  # fmt: skip
    early = json.loads((pub / "round2-smoke-verdict.json").read_text())
    assert early["verdict"] == v
    assert early["dev_picks"] == {m: result["dev_picks"][m] for m in ("dpo", "d2po", "sft-cont")}
    r = _run(str(METHOD_DIR / "recompute_intervals.py"), str(pub / early["outcomes_file"]), "--json",
             "--resamples", str(PRESET["bootstrap"]["n"]))  # fmt: skip
    got = v["intervals"]["sft-cont"]
    same = [x for x in json.loads(r.stdout)["rows"] if x["split"] == "seen+unseen" and x["metric"] == "sr"
            and x["b"].startswith("SFT-continued")]  # fmt: skip
    assert [(x["diff"], x["lo"], x["hi"]) for x in same] == [(got["diff"], got["lo"], got["hi"])]


def test_a_rerun_redoes_nothing_and_a_lost_evaluation_is_redone_alone(run: Path, tmp_path: Path) -> None:
    copy = tmp_path / "r2"
    shutil.copytree(run, copy, symlinks=True)
    lost = copy / "seed0" / "runs" / "dpo-lr0.001-unseen"
    shutil.rmtree(lost)
    published = tmp_path / "results"
    r = _run(str(METHOD_DIR / "run_method.py"), "--preset", "round2-smoke", "--out", str(copy),
             "--publish", str(published))  # fmt: skip
    ran = [line.split()[-1] for line in r.stdout.splitlines() if line.startswith("[run ]")]
    assert ran == ["s0/eval-unseen/dpo-lr0.001", "aggregate"] or ran == ["s0/eval-unseen/dpo-lr0.001"]
    assert (lost / "summary.json").is_file()
    # What is committed: results, the outcomes gzipped (byte-reproducible), table and plot; the
    # intervals recomputed from the gzipped outcomes are the verdict's.
    result = json.loads((published / "round2-smoke.json").read_text())
    gz = published / result["outcomes_file"]
    assert gz.name == "round2-smoke-outcomes.jsonl.gz" and (published / "round2-smoke.md").is_file()
    first = gz.read_bytes()
    _run(str(METHOD_DIR / "run_method.py"), "--preset", "round2-smoke", "--out", str(copy),
         "--publish", str(published))  # fmt: skip
    assert gz.read_bytes() == first
    rows = json.loads(_run(str(METHOD_DIR / "recompute_intervals.py"), str(gz), "--json", "--resamples",
                           str(PRESET["bootstrap"]["n"])).stdout)["rows"]  # fmt: skip
    got = result["verdict"]["intervals"]["dpo"]
    same = [x for x in rows
            if x["split"] == "seen+unseen" and x["metric"] == "sr" and x["b"].startswith("DPO")]  # fmt: skip
    assert [(x["diff"], x["lo"], x["hi"]) for x in same] == [(got["diff"], got["lo"], got["hi"])]
