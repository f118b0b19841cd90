"""Round two's parts that need no training: derived data, the decision rule, the picks, the epoch sizes and
the wait for another invocation (benchmarks/method/derive.py, verdict.py, round2.py)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from votabench.runs.training_data import DataWriter, action_pair, check_row, state_pair, user_turn

METHOD_DIR = Path(__file__).resolve().parents[2] / "benchmarks" / "method"


def _load(name: str):
    if name in sys.modules:
        return sys.modules[name]
    sys.path.insert(0, str(METHOD_DIR))
    spec = importlib.util.spec_from_file_location(name, METHOD_DIR / f"{name}.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


derive = _load("derive")
rule = _load("verdict")


def _pairs_dir(path: Path, n_action: int, n_state: int) -> Path:
    with DataWriter(path) as w:
        for i in range(n_action):
            prompt = user_turn(f"goal {i // 2}\nstate {i // 2}")
            w.write(action_pair(f"trial_T{i // 4}#0", i % 4, prompt, f"Action: find\nObject: cup {i // 2}",
                                f"Action: open\nObject: box {i}"))  # fmt: skip
        for i in range(n_state):
            w.write(state_pair(f"trial_T{i}#0", 0, user_turn(f"state {i}"), f"next {i}", f"wrong {i}"))
    (path / "collect").mkdir()
    (path / "collect" / "manifest.json").write_text(json.dumps({"recipe": None, "note": "the source's"}))
    return path


def test_chosen_answers_are_one_sft_row_per_action_pair(tmp_path: Path) -> None:
    src = _pairs_dir(tmp_path / "pref", 6, 3)
    out = tmp_path / "chosen"
    rec = derive.chosen_answers(src, out)
    rows = derive.read_rows(out / "sft.jsonl")
    pairs = derive.read_rows(src / "action_pairs.jsonl")
    assert rec["n_sft"] == len(rows) == 6 and not (out / "action_pairs.jsonl").exists()
    for row, pair in zip(rows, pairs, strict=True):
        assert check_row(row, out) == "sft"
        assert row["messages"] == pair["prompt"] + pair["chosen"]
        assert (row["episode_id"], row["step"]) == (pair["episode_id"], pair["step"])
    # The source's manifest (the recipe the trainer reads) travels along; the folder is marked whole.
    assert json.loads((out / "collect" / "manifest.json").read_text())["note"] == "the source's"
    assert derive.is_complete(out) and not (tmp_path / "chosen.partial").exists()


def test_chosen_answers_refuse_a_folder_without_action_pairs(tmp_path: Path) -> None:
    src = _pairs_dir(tmp_path / "pref", 0, 2)
    with pytest.raises(ValueError, match="no action pairs"):
        derive.chosen_answers(src, tmp_path / "chosen")
    assert not (tmp_path / "chosen").exists()


def test_shared_source_subsamples_both_kinds_in_proportion_seeded(tmp_path: Path) -> None:
    src = _pairs_dir(tmp_path / "sft", 30, 20)
    a = derive.shared_source(src, tmp_path / "a", 10, "0:0")
    assert (a["n_action_pairs"], a["n_state_pairs"]) == (6, 4)
    assert derive.count_rows(tmp_path / "a" / "action_pairs.jsonl") == 6
    assert derive.count_rows(tmp_path / "a" / "state_pairs.jsonl") == 4
    again = derive.shared_source(src, tmp_path / "again", 10, "0:0")
    other = derive.shared_source(src, tmp_path / "other", 10, "0:1")
    text = {k: (tmp_path / k / "action_pairs.jsonl").read_text() for k in ("a", "again", "other")}
    assert text["a"] == text["again"] and text["a"] != text["other"]
    assert again["seed"] == "0:0" and other["of"] == {"action": 30, "state": 20}
    everything = derive.shared_source(src, tmp_path / "all", 500, "0:0")
    assert (everything["n_action_pairs"], everything["n_state_pairs"]) == (30, 20)


IV = {"diff": 2.0, "lo": 0.5, "hi": 3.5}


def test_the_rule_holds_only_when_both_intervals_are_above_zero() -> None:
    assert rule.decide({"dpo": IV, "sft-cont": IV})["verdict"] == "holds here"
    straddles = {"diff": 1.0, "lo": -0.2, "hi": 2.2}
    res = rule.decide({"dpo": IV, "sft-cont": straddles})
    assert res["verdict"] == "does not hold here" and res["below_zero"] == []
    assert res["statement"].startswith(
        "The paper's claim does not hold here: D²PO − DPO +2.00 [+0.50, +3.50]"
    )
    at_zero = {"diff": 1.0, "lo": 0.0, "hi": 2.0}  # "wholly above 0" excludes 0 itself
    assert rule.decide({"dpo": IV, "sft-cont": at_zero})["verdict"] == "does not hold here"
    below = {"diff": -1.4, "lo": -2.7, "hi": -0.1}
    res = rule.decide({"dpo": IV, "sft-cont": below})
    assert res["below_zero"] == ["sft-cont"] and "worse than SFT-continued" in res["statement"]
    with pytest.raises(ValueError, match="missing: sft-cont"):
        rule.decide({"dpo": IV})


def _outcomes(method: str, lr: float, success: int, seeds=(0, 1)) -> list[dict]:
    return [{"method": method, "lr": lr, "seed": s, "split": split, "episode": f"trial_{split}{t}#{k}",
             "success": success, "pl": float(success)}
            for s in seeds for split in ("seen", "unseen") for t in range(6) for k in range(2)]  # fmt: skip


def test_the_verdict_is_computed_from_outcomes_at_the_picked_rates() -> None:
    pytest.importorskip("numpy")
    outcomes = _outcomes("d2po", 3e-5, 1) + _outcomes("d2po", 1e-4, 0) + _outcomes("dpo", 1e-5, 0)
    outcomes += _outcomes("sft-cont", 1e-5, 0)
    res = rule.verdict(outcomes, {"d2po": 3e-5, "dpo": 1e-5, "sft-cont": 1e-5}, resamples=200)
    assert res["verdict"] == "holds here" and res["intervals"]["dpo"]["diff"] == pytest.approx(100.0)
    assert res["intervals"]["dpo"]["n_episodes"] == 24 and res["intervals"]["dpo"]["n_trials"] == 12
    res = rule.verdict(outcomes, {"d2po": 1e-4, "dpo": 1e-5, "sft-cont": 1e-5}, resamples=200)
    assert res["verdict"] == "does not hold here"


# ------------------------------------------------------------------------------------------ round2.py
@pytest.fixture(scope="module")
def r2():
    pytest.importorskip("torch", reason="the [hf] extra is not installed")
    _load("run_method")
    return _load("round2")


def test_a_tie_goes_to_the_smaller_learning_rate(r2) -> None:
    assert r2.pick_lr({1e-5: 90.0, 3e-5: 92.5, 1e-4: 92.5}) == 3e-5
    assert r2.pick_lr({1e-4: 91.0, 1e-5: 91.0}) == 1e-5
    assert r2.pick_lr({1e-4: 93.0, 1e-5: 91.0}) == 1e-4


def test_the_arms_need_the_primary_methods_and_come_first(r2) -> None:
    preset = _load("run_method").load_preset("round2")
    arms = r2.parse_arms(preset)
    assert [a.name for a in arms[:3]] == ["dpo", "d2po", "sft-cont"]
    assert all(a.lrs == (1e-5, 3e-5, 1e-4) for a in arms)
    assert arms[0].key(1e-4) == "dpo-lr0.0001"
    broken = {**preset, "arms": {k: v for k, v in preset["arms"].items() if k != "sft-cont"}}
    with pytest.raises(SystemExit, match="sft-cont"):
        r2.parse_arms(broken)


def _dev_summary(pipe, seed: int, key: str, sr: float) -> None:
    d = pipe.eval_dir(seed, key, "dev")
    d.mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps({"sr": sr, "complete": True}))
    (d / "episodes.jsonl").write_text("{}\n")


def test_picks_average_dev_over_seeds_and_wait_for_a_live_invocation(r2, tmp_path: Path) -> None:
    preset = _load("run_method").load_preset("round2-smoke")
    preset = {**preset, "seeds": [0], "all_seeds": [0, 1]}
    a = r2.Round2(preset, tmp_path, "round2-smoke")
    assert not a.others_alive() and not a.wait_for_dev()  # dev incomplete and nobody else running
    b = r2.Round2({**preset, "seeds": [1]}, tmp_path, "round2-smoke")
    assert a.others_alive() and b.others_alive()
    b._alive.close()  # b's invocation ends: its lock is released
    assert not a.others_alive()
    for seed in (0, 1):
        for key, _arm, lr in a.models():
            sr = {(0, 1e-4): 50.0, (1, 1e-4): 40.0, (0, 1e-3): 40.0, (1, 1e-3): 50.0}.get((seed, lr), 10.0)
            _dev_summary(a, seed, key, sr)
    assert a.dev_complete() and a.wait_for_dev()
    picks = a.pick_lrs()
    assert picks["dpo"] == {"lr": 1e-4, "dev_sr": {"0.0001": 45.0, "0.001": 45.0}}  # tie: the smaller
    rec = json.loads((tmp_path / "stages.json").read_text())["pick-lr"]
    assert rec["picks"] == picks


def test_one_epoch_is_sized_from_the_rows_and_the_batch(r2, tmp_path: Path) -> None:
    preset = _load("run_method").load_preset("round2-smoke")  # batch 8 = micro-batch 8
    p = r2.Round2(preset, tmp_path / "out", "round2-smoke")
    data = _pairs_dir(tmp_path / "pref", 30, 10)
    arms = {a.name: a for a in p.arms}
    assert p.epoch(arms["dpo"], data)["epoch"] == {"action_pairs": 30, "max_steps": 4}
    # D²PO: 6 action + 2 state pairs per batch (in proportion), an epoch visits every pair once.
    d2po = p.epoch(arms["d2po"], data)["epoch"]
    assert d2po["per_batch"] == {"action": 6, "state": 2} and d2po["max_steps"] == 5
    chosen = tmp_path / "chosen"
    derive.chosen_answers(data, chosen)
    assert p.epoch(arms["sft-chosen"], chosen)["epoch"] == {"sft_rows": 30, "max_steps": 4}


def test_a_stage_whose_large_files_are_gone_is_not_done(tmp_path):
    """A state folder copied without its large files (a backup that keeps small text only) has every
    marker of finished stages; each stage must be redone, not fail the next one on a missing file."""
    rm = _load("run_method")
    P = rm.Pipeline
    ckpt = tmp_path / "S"
    ckpt.mkdir()
    (ckpt / "votabench_train.json").write_text(json.dumps({"status": "finished"}))
    (ckpt / "training_args.bin").write_bytes(b"x")  # small, kept by such a backup: not weights
    assert not P.train_done(ckpt)
    (ckpt / "model.safetensors").write_bytes(b"x")
    assert P.train_done(ckpt)

    data = tmp_path / "data"
    (data / "collect").mkdir(parents=True)
    (data / "collect" / "summary.json").write_text(json.dumps({"n_episodes": 2}))
    assert not P.collect_done(data, 2)
    (data / "collect" / "action.jsonl").write_text("{}\n")
    assert P.collect_done(data, 2) and not P.collect_done(data, 3)

    ev = tmp_path / "eval"
    ev.mkdir()
    (ev / "summary.json").write_text(json.dumps({"complete": True}))
    assert not P.eval_done(ev)
    (ev / "episodes.jsonl").write_text("{}\n")
    assert P.eval_done(ev)


def test_a_stage_another_invocation_holds_is_left_for_later_and_not_run_twice(r2, tmp_path: Path) -> None:
    """Two invocations on one --out share a seed: each runs the stages nobody holds; one held elsewhere is
    deferred (with what needs it), and a stage finished elsewhere while this one waited is not redone."""
    preset = _load("run_method").load_preset("round2-smoke")
    a = r2.Round2({**preset, "seeds": [0], "all_seeds": [0, 1]}, tmp_path, "round2-smoke")
    b = r2.Round2({**preset, "seeds": [0, 1], "all_seeds": [0, 1]}, tmp_path, "round2-smoke")
    ran: list[str] = []
    marker = tmp_path / "made"
    with a.claim("s0/x") as mine:
        assert mine
        assert b.stage("s0/x", lambda: marker.exists(), lambda: ran.append("b")) is False
        assert b.deferred == {"s0/x"} and ran == []
        marker.touch()  # a finishes the stage while b waits
    assert b.stage("s0/x", lambda: marker.exists(), lambda: ran.append("b")) is True
    assert ran == []
    assert b.stage("s0/y", False, lambda: ran.append("b")) is True and ran == ["b"]
    assert json.loads((tmp_path / "stages.json").read_text())["s0/y"]["status"] == "done"
    # An evaluation waits for its model: nothing is trained yet, so it is deferred, not run.
    b.deferred = set()
    assert b.eval_one(0, "dpo-lr0.0001", "dev") is False
    assert b.deferred == {"s0/eval-dev/dpo-lr0.0001"}
    assert not b.eval_dir(0, "dpo-lr0.0001", "dev").exists()


def test_passes_repeat_while_another_invocation_holds_a_stage(r2, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(r2, "POLL_S", 0.0)
    preset = _load("run_method").load_preset("round2-smoke")
    a = r2.Round2({**preset, "seeds": [0], "all_seeds": [0, 1]}, tmp_path, "round2-smoke")
    b = r2.Round2({**preset, "seeds": [1], "all_seeds": [0, 1]}, tmp_path, "round2-smoke")
    passes: list[int] = []

    def one_pass() -> None:  # the other invocation holds the stage for two passes
        passes.append(len(passes))
        if len(passes) < 3:
            a.deferred.add("s1/x")

    assert a.until_done(one_pass) and passes == [0, 1, 2] and not a.quiet
    b._alive.close()  # nobody else alive: a held stage can never come free, so a stops and says so
    passes.clear()
    assert a.until_done(lambda: a.deferred.add("s1/x")) is False


def test_the_early_verdict_refuses_until_the_primary_arms_are_evaluated(r2, tmp_path: Path) -> None:
    preset = _load("run_method").load_preset("round2-smoke")
    p = r2.Round2(preset, tmp_path, "round2-smoke")
    n_primary = sum(len(a.lrs) for a in p.arms if a.name in r2.PRIMARY) * 3 * len(preset["seeds"])
    with pytest.raises(SystemExit, match=f"needs {n_primary} more evaluation"):
        p.primary_verdict()
    assert not (tmp_path / "verdict.json").exists()
