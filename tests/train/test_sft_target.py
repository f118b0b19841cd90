"""``sft_target="chosen"``: SFT on preference rows' chosen answers (the "same prompts" control), and runs
recorded before the newer options resume as the runs they were."""

from __future__ import annotations

import json
import shutil

import pytest
from votabench_d2po.api import build_trainer, train
from votabench_d2po.config import SFTConfig, preset
from votabench_d2po.data import DataError
from votabench_d2po.meta import CHECKPOINT_FILE
from votabench_d2po.options import ConfigError

from votabench.cli.failures import run_app
from votabench.cli.main import app

FAST = dict(batch_size=4, micro_batch_size=4, show_progress=False, warmup_ratio=0.0)


def test_sft_on_chosen_answers_encodes_them_as_the_pairs_do(tiny_text, text_data, tmp_path) -> None:
    cfg = SFTConfig(max_steps=1, sft_target="chosen", **FAST)
    sft = build_trainer("sft", tiny_text, text_data, tmp_path / "sft", cfg)
    pairs = build_trainer("d2po", tiny_text, text_data, tmp_path / "d2po", preset("d2po").replace(**FAST))
    assert sft.report.kept == {"action": 12, "state": 6} and sft.report.ignored_other_type == 12  # SFT rows
    by_source = {e.source: e for e in pairs.examples}
    assert sorted(e.source for e in sft.examples) == sorted(by_source)
    for e in sft.examples:
        p = by_source[e.source]
        assert (e.kind, e.prompt_ids, e.chosen_ids, e.rejected_ids) == (
            p.kind,
            p.prompt_ids,
            p.chosen_ids,
            [],
        )
    # the default reads the SFT rows, none of the pairs
    plain = build_trainer("sft", tiny_text, text_data, tmp_path / "plain", SFTConfig(max_steps=1, **FAST))
    assert plain.report.kept == {"action": 12} and {e.source for e in plain.examples}.isdisjoint(by_source)


def test_the_command_trains_sft_on_an_action_pairs_file(tiny_text, make_data, tmp_path, capsys) -> None:
    data = make_data(tmp_path / "data", n_action=8, n_state=0, images=False)
    pairs = data / "action_pairs.jsonl"
    assert pairs.is_file()
    base = ["train", "sft", "--model", str(tiny_text), "--data", str(pairs), "--no-progress"]
    base += ["--max-steps", "1", "--batch-size", "4", "--micro-batch-size", "4"]
    with pytest.raises(DataError, match="no usable SFT rows"):  # without the option: no SFT rows there
        train("sft", tiny_text, pairs, tmp_path / "none", SFTConfig(max_steps=1, **FAST))
    assert run_app(app, [*base, "--out", str(tmp_path / "run"), "--sft-target", "chosen"]) == 0
    run = json.loads((tmp_path / "run" / "votabench_train.json").read_text())
    assert run["config"]["options"]["sft_target"] == "chosen" and run["status"] == "finished"
    capsys.readouterr()
    argv = ["train", "dpo", *base[2:], "--out", str(tmp_path / "dpo"), "--sft-target", "chosen"]
    assert run_app(app, argv) != 0
    assert "--sft-target applies to sft only" in capsys.readouterr().err and not (tmp_path / "dpo").exists()


def test_bad_values_and_methods_are_refused() -> None:
    with pytest.raises(ConfigError, match="sft_target must be 'messages' or 'chosen', not 'rejected'"):
        SFTConfig(sft_target="rejected")
    from votabench_d2po.api import _check_method

    with pytest.raises(ConfigError, match="sft_target is an sft option; d2po trains on preference rows"):
        _check_method("d2po", preset("d2po").replace(sft_target="chosen"))


def test_a_run_recorded_before_the_newer_options_resumes(tiny_text, text_data, tmp_path) -> None:
    out = tmp_path / "run"
    cfg = preset("d2po").replace(learning_rate=1e-3, max_steps=2, save_steps=1, **FAST)
    train("d2po", tiny_text, text_data, out, cfg)
    shutil.rmtree(out / "checkpoint-2")  # resume from step 1: one step left to train
    records = [out / "votabench_train.json", *(p / CHECKPOINT_FILE for p in out.glob("checkpoint-*"))]
    for path in records:  # as a votabench before state_length_norm and sft_target wrote them
        data = json.loads(path.read_text())
        options = (data if path.name == "votabench_train.json" else data["run"])["config"]["options"]
        del options["state_length_norm"], options["sft_target"]
        path.write_text(json.dumps(data))
    res = train("d2po", tiny_text, text_data, out, cfg, resume=True)
    assert res.global_step == 2 and not res.interrupted
    with pytest.raises(ConfigError, match=r"state_length_norm \(was False, now True\) differs"):
        train("d2po", tiny_text, text_data, out, cfg.replace(state_length_norm=True), resume=True)
