"""Vision-language models: Qwen2-VL trains with images end to end; LLaVA-NeXT and Mllama batches are right.

LLaVA-NeXT and Mllama are built here from tiny configs (random weights, the factory's tokenizer plus
their image token, transformers' PIL image processors), so no torchvision and no download is needed.
"""

from __future__ import annotations

import json
import math

import pytest
import torch
from safetensors.torch import load_file
from votabench_d2po.api import train
from votabench_d2po.collators import PreferenceCollator, VisionInputs
from votabench_d2po.config import preset
from votabench_d2po.data import load_rows
from votabench_d2po.encoding import Encoder
from votabench_d2po.loss import forward_logps

FAST = dict(batch_size=4, micro_batch_size=4, warmup_ratio=0.0, show_progress=False, logging_steps=1)
QWEN_IMAGE = "<|vision_start|><|image_pad|><|vision_end|>"


def test_qwen2_vl_trains_with_images(tiny_vlm, vlm_data, tmp_path):
    from transformers import AutoModelForImageTextToText

    cfg = preset("d2po").replace(learning_rate=3e-3, max_steps=4, **FAST)
    res = train("d2po", tiny_vlm, vlm_data, tmp_path / "vlm", cfg)
    loss = [h["loss"] for h in res.log_history if "loss" in h and "train_runtime" not in h]
    assert loss[0] == pytest.approx(2 * math.log(2), abs=1e-5) and loss[-1] < loss[0]
    before, after = (
        load_file(str(tiny_vlm / "model.safetensors")),
        load_file(str(res.out_dir / "model.safetensors")),
    )
    vision = [k for k in before if "visual" in k]
    assert vision and any(
        not torch.equal(before[k], after[k]) for k in vision
    )  # gradients reached the images
    model = AutoModelForImageTextToText.from_pretrained(res.out_dir)
    assert model.config.model_type == "qwen2_vl"
    assert (res.out_dir / "preprocessor_config.json").is_file()
    # image prompts: the checkpoint says so, and `eval --policy hf` then defaults to --observation image
    assert json.loads((res.out_dir / "votabench.json").read_text())["recipe"]["observation"] == "image"


def _examples(proc, data, vision=True):
    rows, report = load_rows(data, "pair")
    return Encoder(proc, vision=vision, max_length=4096).encode_all(rows, False, report)


def _padding_invariant(model, collator, exs) -> float:
    with torch.no_grad():
        batched, _ = forward_logps(model, collator(exs))
        alone = torch.cat([forward_logps(model, collator([e]))[0] for e in exs])
    alone = torch.cat([alone[0::2], alone[1::2]])
    return (batched - alone).abs().max().item()


def test_qwen2_vl_batches_score_like_single_sequences(tiny_vlm, vlm_data):
    from transformers import AutoModelForImageTextToText
    from votabench_hf.processing import load_processor

    proc = load_processor(tiny_vlm, vision=True)
    exs = _examples(proc, vlm_data)
    assert all(e.images for e in exs)
    assert len({len(e.prompt_ids) for e in exs}) > 1  # images of different sizes: different token counts
    model = AutoModelForImageTextToText.from_pretrained(tiny_vlm, dtype=torch.float64)
    collator = PreferenceCollator(VisionInputs("qwen2_vl", proc), proc.tokenizer.pad_token_id)
    assert _padding_invariant(model, collator, exs[:4]) < 1e-8


@pytest.fixture(scope="module")
def tokenizer():
    from votabench_hf.tiny import build_tokenizer

    tok = build_tokenizer()
    tok.add_special_tokens({"additional_special_tokens": ["<image>", "<|image|>"]})
    tok.bos_token = "<|endoftext|>"  # Mllama's processor needs a bos token
    return tok


def _llava(tok):
    from transformers import (
        LlavaNextConfig,
        LlavaNextForConditionalGeneration,
        LlavaNextImageProcessorPil,
        LlavaNextProcessor,
    )

    pinpoints = [[28, 28], [28, 56], [56, 28]]
    ip = LlavaNextImageProcessorPil(
        size={"shortest_edge": 28}, crop_size={"height": 28, "width": 28}, image_grid_pinpoints=pinpoints
    )
    proc = LlavaNextProcessor(
        image_processor=ip,
        tokenizer=tok,
        patch_size=14,
        vision_feature_select_strategy="default",
        image_token="<image>",
        num_additional_image_tokens=1,
        chat_template=tok.chat_template.replace(QWEN_IMAGE, "<image>"),
    )
    cfg = LlavaNextConfig(
        text_config=dict(
            model_type="qwen2", vocab_size=len(tok), hidden_size=32, intermediate_size=64,
            num_hidden_layers=1, num_attention_heads=2, num_key_value_heads=1,
        ),
        vision_config=dict(
            model_type="clip_vision_model", hidden_size=16, intermediate_size=32, num_hidden_layers=1,
            num_attention_heads=2, image_size=28, patch_size=14, projection_dim=16,
        ),
        image_token_id=tok.convert_tokens_to_ids("<image>"),
        image_grid_pinpoints=pinpoints,
        vision_feature_layer=-1,
    )  # fmt: skip
    torch.manual_seed(0)
    return proc, LlavaNextForConditionalGeneration(cfg).double()


def _mllama(tok):
    from transformers import (
        MllamaConfig,
        MllamaForConditionalGeneration,
        MllamaImageProcessorPil,
        MllamaProcessor,
    )

    proc = MllamaProcessor(
        image_processor=MllamaImageProcessorPil(max_image_tiles=4, size={"height": 28, "width": 28}),
        tokenizer=tok,
        chat_template=tok.chat_template.replace(QWEN_IMAGE, "<|image|>"),
    )
    cfg = MllamaConfig(
        text_config=dict(
            vocab_size=len(tok) + 8, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
            num_attention_heads=2, num_key_value_heads=1, cross_attention_layers=[1], pad_token_id=0,
            bos_token_id=tok.bos_token_id, eos_token_id=tok.eos_token_id,
        ),
        vision_config=dict(
            hidden_size=16, intermediate_size=32, num_hidden_layers=2, num_global_layers=1, attention_heads=2,
            image_size=28, patch_size=14, max_num_tiles=4, vision_output_dim=32,
            intermediate_layers_indices=[0],
        ),
        image_token_index=tok.convert_tokens_to_ids("<|image|>"),
    )  # fmt: skip
    torch.manual_seed(0)
    model = MllamaForConditionalGeneration(cfg).double()
    with torch.no_grad():  # cross-attention gates start at 0 (tanh(0) = 0): open them so images matter
        for name, p in model.named_parameters():
            if "cross_attn" in name and "gate" in name:
                p.fill_(1.0)
    return proc, model


@pytest.mark.parametrize("family,build", [("llava_next", _llava), ("mllama", _mllama)])
def test_llava_next_and_mllama_batches_train_and_score_like_single_sequences(
    tokenizer, vlm_data, family, build
):
    proc, model = build(tokenizer)
    exs = _examples(proc, vlm_data)[:4]
    collator = PreferenceCollator(VisionInputs(family, proc), tokenizer.pad_token_id)
    batch = collator(exs)
    assert "pixel_values" in batch
    assert _padding_invariant(model, collator, exs) < 1e-8
    model.train()
    logps, _ = forward_logps(model, batch)
    logps.sum().backward()
    vision = [p for n, p in model.named_parameters() if "vision" in n]
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in vision)  # the images are used


def test_mllama_cross_attention_mask_covers_the_answer(tokenizer, vlm_data):
    proc, model = _mllama(tokenizer)
    exs = _examples(proc, vlm_data)[:2]
    collator = PreferenceCollator(VisionInputs("mllama", proc), tokenizer.pad_token_id)
    batch = collator(exs)
    cam, mask = batch["cross_attention_mask"], batch["attention_mask"]
    image_id = tokenizer.convert_tokens_to_ids("<|image|>")
    k = batch["completion_ids"].shape[1]
    for i in range(cam.shape[0]):
        start = int((batch["input_ids"][i] == image_id).nonzero()[0])
        assert cam[i, start:, 0].amax(-1).eq(1).all()  # every token from the image on, answer included
        assert cam[i, :start].sum() == 0 and mask[i, start:].all()
        answer = batch["completion_mask"][i].bool()
        assert cam[i, -k:][answer, 0].amax(-1).eq(1).all()
    # and the answer's score depends on the image through that mask
    with torch.no_grad():
        base, _ = forward_logps(model, batch)
        other = dict(batch, pixel_values=torch.randn_like(batch["pixel_values"]))
        moved, _ = forward_logps(model, other)
    assert (base - moved).abs().max() > 1e-6
