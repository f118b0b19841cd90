"""One-H100 training benchmark on a Qwen2-VL-7B-shaped model (random weights), under 10 minutes.

    python benchmarks/gpu/bench_qwen2vl_7b.py [--steps 6] [--json out.json]

NOT run in CI and not on CPU: it needs one 80 GB GPU. It builds a model with Qwen2-VL-7B's shapes
(hidden 3584, 28 layers, 152k vocabulary, a 32-block 1280-wide vision tower; ~8.3B parameters) with
random bf16 weights and the tiny factory's tokenizer and image processor (448×448 images: 256 image
tokens per prompt), writes preference pairs shaped like the paper's (a long step history, an image,
a short reasoning + action answer) and trains, each configuration in its own process:

* ``sft-lora``, ``dpo-lora-live`` (reference = the adapter-disabled base), ``dpo-lora-precomputed``,
  all bf16 with gradient checkpointing and LoRA r=64 on all linear layers;
* ``trl-dpo-lora``: the same pairs through TRL's DPOTrainer with the same LoRA, if TRL can build a
  processor for the model here (it needs torchvision for Qwen2-VL); otherwise the row says why.

Full-parameter 7B training does not fit one 80 GB GPU with AdamW (fp32 master weights + moments are
~100 GB); it needs ZeRO-3 over several GPUs (``configs/zero3.yaml``), which is out of this script's scope.

Prints tokens/s (policy forward tokens per second of optimizer steps after the first), peak GPU
memory (``torch.cuda.max_memory_allocated``) and the ratios to TRL, as a markdown table.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIGS = ("sft-lora", "dpo-lora-live", "dpo-lora-precomputed", "trl-dpo-lora")
HERE = Path(__file__).resolve()


def _bench_train():
    spec = importlib.util.spec_from_file_location("bench_train", HERE.parents[1] / "bench_train.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def build_model(out: Path, smoke: bool = False) -> Path:
    import torch
    from transformers import Qwen2VLConfig, Qwen2VLForConditionalGeneration, Qwen2VLImageProcessorPil
    from votabench_hf.tiny import build_tiny_vlm

    build_tiny_vlm(out)  # tokenizer, chat template, processor files; config and weights replaced below
    tiny = Qwen2VLConfig.from_pretrained(out)
    text = tiny.text_config.to_dict()
    text.update(
        hidden_size=3584, intermediate_size=18944, num_hidden_layers=28, num_attention_heads=28,
        num_key_value_heads=4, vocab_size=152064, max_position_embeddings=32768, tie_word_embeddings=False,
        rope_parameters={"rope_type": "default", "rope_theta": 1e6, "mrope_section": [16, 24, 24]},
    )  # fmt: skip
    vision = dict(
        depth=32, embed_dim=1280, hidden_size=3584, mlp_ratio=4, num_heads=16, in_channels=3,
        patch_size=14, spatial_merge_size=2, temporal_patch_size=2,
    )  # fmt: skip
    if smoke:  # same code path, toy sizes: lets CPU CI check the script without a GPU
        text.update(
            hidden_size=64,
            intermediate_size=128,
            num_hidden_layers=2,
            num_attention_heads=4,
            num_key_value_heads=2,
            vocab_size=2048,
            rope_parameters={"rope_type": "default", "rope_theta": 1e6, "mrope_section": [2, 3, 3]},
        )
        vision.update(depth=1, embed_dim=32, hidden_size=64, num_heads=2)
    cfg = Qwen2VLConfig(
        text_config=text,
        vision_config=vision,
        image_token_id=tiny.image_token_id,
        video_token_id=tiny.video_token_id,
        vision_start_token_id=tiny.vision_start_token_id,
        vision_end_token_id=tiny.vision_end_token_id,
        tie_word_embeddings=False,
    )
    torch.manual_seed(0)
    with torch.device("cuda" if torch.cuda.is_available() else "cpu"):
        model = Qwen2VLForConditionalGeneration(cfg).to(torch.bfloat16)
    print(f"parameters: {sum(p.numel() for p in model.parameters()) / 1e9:.2f}B", flush=True)
    model.save_pretrained(out)
    del model
    torch.cuda.empty_cache()
    ip = Qwen2VLImageProcessorPil.from_pretrained(out)
    side = 112 if smoke else 448
    ip.min_pixels = ip.max_pixels = side * side
    ip.size = {"shortest_edge": side * side, "longest_edge": side * side}
    ip.save_pretrained(out)
    return out


def build_data(out: Path, n_pairs: int, side: int = 448) -> Path:
    import random

    from PIL import Image

    from votabench.runs.training_data import DataWriter, action_pair, sft_row, user_turn

    rng = random.Random(0)
    objs = ["apple", "fridge", "microwave", "mug", "knife", "counter top", "sink", "plate"]
    skills = ["find", "pick up", "put down", "open", "close", "turn on", "turn off", "slice"]
    with DataWriter(out) as w:
        for i in range(n_pairs):
            img = w.save_image(Image.new("RGB", (side, side), (rng.randrange(256), 90, 160)), f"s{i}.png")
            hist = " ".join(
                f"#Step {k}: {rng.choice(skills)} {rng.choice(objs)} (this action success)" for k in range(12)
            )
            prompt = user_turn(f"Goal: put a heated apple in the fridge. Previous Steps: {hist}", n_images=1)
            good = (
                "Reasoning: the apple must be heated in the microwave first.\nAction: open\nObject: microwave"
            )
            bad = f"Reasoning: the fridge is where it goes.\nAction: find\nObject: {rng.choice(objs)}"
            w.write(action_pair(f"ep{i}", 3, prompt, good, bad, images=[img]))
            w.write(sft_row(f"ep{i}", 3, prompt, good, images=[img]))
    return out


def run_one(name: str, work: Path, steps: int, micro: int) -> dict:
    import torch
    from votabench_d2po.api import build_trainer
    from votabench_d2po.config import DPOConfig, LoraOptions, SFTConfig

    bt = _bench_train()
    meter = bt.Meter()
    model, data = work / "model", work / "data"
    common = dict(
        batch_size=micro, micro_batch_size=micro, max_steps=steps, warmup_ratio=0.0, learning_rate=1e-5,
        show_progress=False, save_steps=10**6, logging_steps=10**6, bf16=True, model_dtype="bfloat16",
        gradient_checkpointing=True, lora=LoraOptions(r=64, alpha=128, dropout=0.0), max_length=8192,
    )  # fmt: skip
    extra: dict = {}
    if name == "trl-dpo-lora":
        try:
            trainer = _trl(model, data, work / name, steps, micro)
        except Exception as e:  # recorded in the table, never hidden
            return {"config": name, "error": " ".join(f"{type(e).__name__}: {e}".split())[:200]}
    elif name == "sft-lora":
        trainer = build_trainer("sft", model, data, work / name, SFTConfig(**common)).trainer
    else:
        ref = "precomputed" if name.endswith("precomputed") else "live"
        t0 = time.perf_counter()
        cfg = DPOConfig(kinds=("action",), reference=ref, **common)
        trainer = build_trainer("dpo", model, data, work / name, cfg).trainer
        if ref == "precomputed":
            extra["precompute_s"] = time.perf_counter() - t0
    trainer.data_collator = meter.wrap(trainer.data_collator)
    trainer.add_callback(meter.callback())
    if torch.cuda.is_available():
        torch.cuda.reset_peak_memory_stats()
    trainer.train()
    return {"config": name, **meter.result(), "peak_mb": bt.peak_memory_mb(), **extra}


def _trl(model: Path, data: Path, work: Path, steps: int, micro: int):
    import datasets
    import torch
    from peft import LoraConfig
    from PIL import Image
    from transformers import AutoModelForImageTextToText, AutoProcessor
    from trl import DPOConfig, DPOTrainer
    from votabench_d2po.data import load_rows

    rows, _ = load_rows(data, "pair", ("action",))
    ds = datasets.Dataset.from_list(
        [
            {
                "prompt": r.data["prompt"], "chosen": r.data["chosen"], "rejected": r.data["rejected"],
                "images": [Image.open(p).convert("RGB") for p in r.image_paths()],
            }
            for r in rows
        ]
    )  # fmt: skip
    args = DPOConfig(
        output_dir=str(work), per_device_train_batch_size=micro, max_steps=steps, learning_rate=1e-5,
        beta=0.1, loss_type=["sigmoid"], report_to="none", bf16=True, max_length=None, save_strategy="no",
        logging_steps=10**6, disable_tqdm=True, gradient_checkpointing=True,
        use_cpu=not torch.cuda.is_available(),  # --smoke only
    )  # fmt: skip
    return DPOTrainer(
        model=AutoModelForImageTextToText.from_pretrained(model, dtype=torch.bfloat16),
        args=args,
        train_dataset=ds,
        processing_class=AutoProcessor.from_pretrained(model),
        peft_config=LoraConfig(r=64, lora_alpha=128, lora_dropout=0.0, target_modules="all-linear"),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--micro", type=int, default=2, help="pairs (or SFT rows) per step")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--work", type=Path, help="reuse a built model/data directory")
    ap.add_argument("--smoke", action="store_true", help="toy sizes on any device: checks the script only")
    ap.add_argument("--one", choices=CONFIGS, help=argparse.SUPPRESS)
    a = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch

    if not torch.cuda.is_available() and not a.smoke:
        raise SystemExit("this benchmark needs a CUDA GPU (80 GB); see benchmarks/bench_train.py for CPU")
    if a.one:
        print(json.dumps(run_one(a.one, a.work, a.steps, a.micro)))
        return
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-7b-") as tmp:
        work = a.work or Path(tmp)
        if not (work / "model" / "config.json").is_file():
            build_model(work / "model", a.smoke)
            build_data(work / "data", a.micro * (a.steps + 1), 112 if a.smoke else 448)
        print(f"built in {time.perf_counter() - t0:.0f} s", flush=True)
        results = []
        for name in CONFIGS:
            cmd = [sys.executable, str(HERE), "--one", name, "--work", str(work), "--steps", str(a.steps)]
            cmd += ["--micro", str(a.micro)] + (["--smoke"] if a.smoke else [])
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                results.append({"config": name, "error": proc.stderr.strip().splitlines()[-1][:300]})
            else:
                results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
            print(json.dumps(results[-1]), flush=True)
    device = torch.cuda.get_device_name() if torch.cuda.is_available() else "CPU (smoke)"
    trl = next((r for r in results if r["config"] == "trl-dpo-lora" and "error" not in r), None)
    print(f"\nQwen2-VL-7B shape, random bf16 weights, LoRA r=64, {a.micro} pairs/step, {device}\n")
    print("| config | tokens/s | × TRL | s/step | peak GiB | peak / TRL |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in results:
        if "error" in r:
            print(f"| {r['config']} | failed: {r['error']} | | | | |")
            continue
        ratio = f"{r['tokens_per_s'] / trl['tokens_per_s']:.2f}" if trl else "n/a"
        mem = f"{r['peak_mb'] / trl['peak_mb']:.2f}" if trl else "n/a"
        print(
            f"| {r['config']} | {r['tokens_per_s']:.0f} | {ratio} | {r['s_per_step']:.2f} | "
            f"{r['peak_mb'] / 1024:.1f} | {mem} |"
        )
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    if a.json:
        a.json.write_text(json.dumps({"device": device, "results": results}, default=str))


if __name__ == "__main__":
    main()
