"""End-to-end training runs on a tiny real Qwen2: learning happens, checkpoints load by path, resume works."""

from __future__ import annotations

import json
import math

import pytest
import torch
from safetensors.torch import load_file
from votabench_d2po.api import train
from votabench_d2po.config import ConfigError, DPOConfig, LoraOptions, SFTConfig, preset

FAST = dict(batch_size=4, micro_batch_size=4, warmup_ratio=0.0, show_progress=False, logging_steps=1)


def _weights(path) -> dict[str, torch.Tensor]:
    return load_file(str(path / "model.safetensors"))


def _logs(result, key: str) -> list[float]:
    return [h[key] for h in result.log_history if key in h and "train_runtime" not in h]


def test_dpo_learns_from_ln2_and_the_checkpoint_loads_by_path(tiny_text, text_data, tmp_path):
    from transformers import AutoModelForCausalLM, AutoTokenizer

    cfg = preset("dpo").replace(learning_rate=2e-3, max_steps=6, **FAST)
    res = train("dpo", tiny_text, text_data, tmp_path / "dpo", cfg)
    loss, margin = _logs(res, "loss"), _logs(res, "rewards/margins")
    assert loss[0] == pytest.approx(math.log(2), abs=1e-6)  # policy == reference at the first step
    assert margin[0] == pytest.approx(0.0, abs=1e-6)
    assert loss[-1] < loss[0] - 0.05 and margin[-1] > margin[0] + 0.1
    assert _logs(res, "rewards/accuracies")[-1] > 0.5
    assert "rewards/chosen/action" in res.log_history[0] and "rewards/chosen/state" not in res.log_history[0]
    before, after = _weights(tiny_text), _weights(res.out_dir)
    assert any(not torch.equal(before[k], after[k]) for k in before)
    model = AutoModelForCausalLM.from_pretrained(res.out_dir)
    tok = AutoTokenizer.from_pretrained(res.out_dir)
    assert tok.chat_template and model.config.model_type == "qwen2"
    run = json.loads((res.out_dir / "votabench_train.json").read_text())
    assert run["config"]["method"] == "dpo" and run["data_report"]["kept"] == {"action": 12}
    assert (res.out_dir / "metrics.jsonl").read_text().count("\n") >= 6


def test_d2po_logs_both_kinds_and_the_hf_policy_loads_the_checkpoint(tiny_text, text_data, tmp_path):
    cfg = preset("d2po").replace(learning_rate=2e-3, max_steps=4, state_per_batch=1, **FAST)
    res = train("d2po", tiny_text, text_data, tmp_path / "d2po", cfg)
    first = next(h for h in res.log_history if "loss" in h)
    assert first["loss"] == pytest.approx(2 * math.log(2), abs=1e-6)  # ln2 (action) + λ·ln2 (state), λ = 1
    assert first["pair_loss/action"] == pytest.approx(math.log(2), abs=1e-6)
    assert {"rewards/margins/action", "rewards/margins/state", "rewards/accuracies/state"} <= set(first)
    assert _logs(res, "loss")[-1] < first["loss"]
    from votabench_hf.policy import HFPolicy

    policy = HFPolicy(model=str(res.out_dir), device="cpu", max_tokens=8)
    assert policy.name == "hf"


def test_resume_continues_where_the_checkpoint_stopped(tiny_text, text_data, tmp_path):
    cfg = preset("d2po").replace(learning_rate=2e-3, max_steps=4, save_steps=2, **FAST)
    whole = train("d2po", tiny_text, text_data, tmp_path / "whole", cfg)
    from transformers import TrainerCallback

    class Interrupt(TrainerCallback):  # the job dies after step 2 (same schedule as the whole run)
        def on_step_end(self, args, state, control, **kwargs):
            if state.global_step == 2:
                control.should_training_stop = True

    train("d2po", tiny_text, text_data, tmp_path / "part", cfg, callbacks=[Interrupt()])
    assert (tmp_path / "part" / "checkpoint-2").is_dir()
    resumed = train("d2po", tiny_text, text_data, tmp_path / "part", cfg, resume=True)
    assert resumed.log_history[-1]["step"] == 4
    assert _logs(resumed, "loss")[-2:] == pytest.approx(_logs(whole, "loss")[-2:], abs=1e-5)
    w, r = _weights(whole.out_dir), _weights(resumed.out_dir)
    assert max((w[k] - r[k]).abs().max().item() for k in w) < 1e-5
    with pytest.raises(ConfigError, match="no complete checkpoint"):
        train("d2po", tiny_text, text_data, tmp_path / "fresh", cfg, resume=True)


def test_lora_uses_the_adapter_disabled_base_as_reference_and_saves_a_merged_model(
    tiny_text, text_data, tmp_path
):
    from transformers import AutoModelForCausalLM, AutoTokenizer

    lora = LoraOptions(r=4, alpha=8, dropout=0.0)  # with gradient checkpointing, as a 7B on one GPU runs
    cfg = preset("dpo").replace(
        learning_rate=5e-3, max_steps=3, lora=lora, gradient_checkpointing=True, **FAST
    )
    res = train("dpo", tiny_text, text_data, tmp_path / "lora", cfg)
    assert _logs(res, "loss")[0] == pytest.approx(math.log(2), abs=1e-6)
    assert _logs(res, "rewards/margins")[-1] > 0
    merged = AutoModelForCausalLM.from_pretrained(res.out_dir)  # plain model: no PEFT needed to load it
    assert not any("lora" in n for n, _ in merged.named_parameters())
    # the processor is saved beside the merged weights too (save_model is not what writes them under LoRA)
    assert AutoTokenizer.from_pretrained(res.out_dir).chat_template
    assert AutoTokenizer.from_pretrained(res.out_dir / "checkpoint-3").chat_template
    before, after = _weights(tiny_text), _weights(res.out_dir)
    assert any(not torch.equal(before[k], after[k]) for k in before)


def test_precomputed_reference_run_trains(tiny_text, text_data, tmp_path):
    cfg = preset("d2po").replace(learning_rate=2e-3, max_steps=3, reference="precomputed", **FAST)
    res = train("d2po", tiny_text, text_data, tmp_path / "pre", cfg)
    assert res.ref_cache is not None and res.ref_cache.parent == tmp_path / "pre" / "ref_logps"
    assert _logs(res, "loss")[0] == pytest.approx(2 * math.log(2), abs=1e-5)
    assert _logs(res, "loss")[-1] < _logs(res, "loss")[0]


def test_sft_trains_on_answer_tokens_only(tiny_text, text_data, tmp_path):
    from votabench_d2po.api import build_trainer

    cfg = preset("sft").replace(learning_rate=3e-3, max_steps=5, **FAST)
    built = build_trainer("sft", tiny_text, text_data, tmp_path / "b", cfg)
    batch = built.trainer.data_collator(built.examples[:3])
    assert batch["completion_mask"].sum(1).tolist() == [len(e.chosen_ids) for e in built.examples[:3]]
    # the scored targets are exactly the answer tokens
    for row, m, e in zip(batch["completion_ids"], batch["completion_mask"], built.examples[:3], strict=True):
        assert row[m.bool()].tolist() == e.chosen_ids
    # our loss on one unpadded row equals transformers' own cross-entropy with the prompt masked (-100)
    e = built.examples[0]
    ids = torch.tensor([e.prompt_ids + e.chosen_ids])
    labels = torch.tensor([[-100] * len(e.prompt_ids) + e.chosen_ids])
    model = built.trainer.model
    with torch.no_grad():
        hf_loss = model(input_ids=ids, labels=labels).loss.item()
        ours = built.trainer.compute_loss(model, built.trainer.data_collator([e])).item()
    assert ours == pytest.approx(hf_loss, abs=1e-5)
    res = train("sft", tiny_text, text_data, tmp_path / "sft", cfg)
    loss = _logs(res, "loss")
    assert loss[0] == pytest.approx(ours, rel=0.5) and loss[-1] < loss[0] - 0.3


def test_config_validation_names_the_option():
    with pytest.raises(ConfigError, match="beta"):
        DPOConfig(beta=0).validate()
    with pytest.raises(ConfigError, match="lam"):
        DPOConfig(lam=-1).validate()
    with pytest.raises(ConfigError, match="not a multiple"):
        SFTConfig(batch_size=32, micro_batch_size=5).accumulation(world_size=1)
    assert SFTConfig(batch_size=32, micro_batch_size=4).accumulation(world_size=2) == 4
    with pytest.raises(ConfigError, match="state_per_batch"):
        DPOConfig(micro_batch_size=4, state_per_batch=4).validate()
    p = preset("d2po")
    assert (p.learning_rate, p.epochs, p.batch_size, p.lam) == (5e-7, 1, 32, 1.0)
    s = preset("sft")
    assert (s.learning_rate, s.epochs, s.batch_size) == (3e-5, 3, 32)
