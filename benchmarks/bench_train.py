"""Training throughput and peak memory: our SFT / DPO (live or precomputed reference) vs TRL's DPOTrainer.

    python benchmarks/bench_train.py [--steps 6] [--json out.json]

Every configuration runs in its own subprocess (peak memory is per process: ``ru_maxrss`` on CPU,
``torch.cuda.max_memory_allocated`` on GPU) on the same model, the same preference pairs and the same
micro-batch size, so the rows are comparable side by side. The model is a Qwen2 shaped for the job:
random weights, the tiny factory's tokenizer, and a 32k-row LM head like real LMs (the head's
[tokens × vocab] logits are what our left-padded ``logits_to_keep`` forward avoids for prompt tokens).
Prompts are long (a step history, like the planner's), answers short, as in the paper's data.

tokens/s counts the non-pad tokens of the policy forward (prompt + answer, chosen and rejected) per
second of optimizer steps after the first (warm-up) step. On CPU each child runs one torch thread and
the table also gives tokens per CPU-second of the process, which other load on a shared machine
disturbs far less than wall time; on GPU, wall time after ``cuda.synchronize``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIGS = ("sft", "dpo-live", "dpo-precomputed", "trl-dpo")


def build_model(out: Path, hidden: int, layers: int, vocab: int) -> Path:
    import torch
    from transformers import Qwen2Config, Qwen2ForCausalLM
    from votabench_hf.tiny import build_tokenizer

    tok = build_tokenizer()
    cfg = Qwen2Config(
        vocab_size=vocab,
        hidden_size=hidden,
        intermediate_size=4 * hidden,
        num_hidden_layers=layers,
        num_attention_heads=max(hidden // 64, 1),
        num_key_value_heads=max(hidden // 128, 1),
        tie_word_embeddings=False,
        pad_token_id=tok.pad_token_id,
        eos_token_id=tok.eos_token_id,
    )
    torch.manual_seed(0)
    Qwen2ForCausalLM(cfg).save_pretrained(out)
    tok.save_pretrained(out)
    return out


def build_data(out: Path, n_pairs: int) -> Path:
    import random

    from votabench.runs.training_data import DataWriter, action_pair, sft_row, user_turn

    rng = random.Random(0)
    objs = ["apple", "fridge", "microwave", "mug", "knife", "counter top", "sink", "plate"]
    skills = ["find", "pick up", "put down", "open", "close", "turn on", "turn off", "slice"]
    with DataWriter(out) as w:
        for i in range(n_pairs):
            steps = " ".join(
                f"#Step {k}: {rng.choice(skills)} {rng.choice(objs)} (this action success)"
                for k in range(1, 13)
            )
            prompt = user_turn(
                f"Goal: put a heated {rng.choice(objs)} in the fridge. Previous Steps: {steps}"
            )
            good = f"Reasoning: the {rng.choice(objs)} must be heated first.\nAction: open\nObject: microwave"
            bad = f"Reasoning: go to the fridge.\nAction: find\nObject: {rng.choice(objs)}"
            w.write(action_pair(f"ep{i}", 3, prompt, good, bad))
            w.write(sft_row(f"ep{i}", 3, prompt, good))
    return out


def peak_memory_mb() -> float:
    import torch

    if torch.cuda.is_available():
        return torch.cuda.max_memory_allocated() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


class Meter:
    """Counts tokens seen by a collator and times optimizer steps after the first."""

    def __init__(self) -> None:
        self.tokens: list[int] = []
        self.step_times: list[float] = []
        self.cpu_times: list[float] = []
        self._t = self._c = 0.0

    def wrap(self, collator):
        def call(examples):
            batch = collator(examples)
            self.tokens.append(int(batch["attention_mask"].sum()))
            return batch

        return call

    def callback(self):
        from transformers import TrainerCallback

        meter = self

        class StepTimer(TrainerCallback):
            def on_step_begin(self, args, state, control, **kwargs):
                meter._sync()
                meter._t, meter._c = time.perf_counter(), time.process_time()

            def on_step_end(self, args, state, control, **kwargs):
                meter._sync()
                meter.step_times.append(time.perf_counter() - meter._t)
                meter.cpu_times.append(time.process_time() - meter._c)

        return StepTimer()

    @staticmethod
    def _sync() -> None:
        import torch

        if torch.cuda.is_available():
            torch.cuda.synchronize()

    def result(self) -> dict:
        # the first step is warm-up; each step consumed one batch (grad_accum = 1)
        timed, cpu = self.step_times[1:], self.cpu_times[1:]
        toks = self.tokens[1 : 1 + len(timed)]
        return {
            "tokens_per_s": sum(toks) / sum(timed),
            "tokens_per_cpu_s": sum(toks) / sum(cpu),
            "s_per_step": sum(timed) / len(timed),
        }


def run_one(name: str, model: Path, data: Path, work: Path, steps: int, micro: int, bf16: bool) -> dict:
    from votabench_d2po.api import build_trainer
    from votabench_d2po.config import DPOConfig, SFTConfig

    meter = Meter()
    common = dict(
        batch_size=micro,
        micro_batch_size=micro,
        max_steps=steps,
        warmup_ratio=0.0,
        learning_rate=1e-6,
        show_progress=False,
        save_steps=10**6,
        logging_steps=10**6,
        bf16=bf16,
    )
    extra: dict = {}
    if name == "trl-dpo":
        trainer = _trl_trainer(model, data, work, steps, micro, bf16)
    else:
        t0 = time.perf_counter()
        if name == "sft":
            built = build_trainer("sft", model, data, work, SFTConfig(**common))
        else:
            ref = "precomputed" if name == "dpo-precomputed" else "live"
            built = build_trainer(
                "dpo", model, data, work, DPOConfig(kinds=("action",), reference=ref, **common)
            )
            if ref == "precomputed":
                extra["precompute_s"] = time.perf_counter() - t0
        trainer = built.trainer
    trainer.data_collator = meter.wrap(trainer.data_collator)
    trainer.add_callback(meter.callback())
    trainer.train()
    return {"config": name, **meter.result(), "peak_mb": peak_memory_mb(), **extra}


def _trl_trainer(model: Path, data: Path, work: Path, steps: int, micro: int, bf16: bool):
    import datasets
    from transformers import AutoModelForCausalLM
    from trl import DPOConfig, DPOTrainer
    from votabench_d2po.data import load_rows
    from votabench_hf.processing import load_processor

    rows, _ = load_rows(data, "pair", ("action",))

    def flat(msgs):
        return [
            {"role": m["role"], "content": "".join(p.get("text", "") for p in m["content"])} for m in msgs
        ]

    ds = datasets.Dataset.from_list(
        [{k: flat(r.data[k]) for k in ("prompt", "chosen", "rejected")} for r in rows]
    )
    args = DPOConfig(
        output_dir=str(work),
        per_device_train_batch_size=micro,
        max_steps=steps,
        learning_rate=1e-6,
        beta=0.1,
        loss_type=["sigmoid"],
        report_to="none",
        bf16=bf16,
        max_length=None,
        save_strategy="no",
        logging_steps=10**6,
        disable_tqdm=True,
        gradient_checkpointing=False,
    )
    return DPOTrainer(
        model=AutoModelForCausalLM.from_pretrained(model),
        args=args,
        train_dataset=ds,
        processing_class=load_processor(model, vision=False),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--micro", type=int, default=4, help="pairs (or SFT rows) per step")
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--layers", type=int, default=4)
    ap.add_argument("--vocab", type=int, default=32768)
    ap.add_argument("--bf16", action="store_true")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--one", choices=CONFIGS, help=argparse.SUPPRESS)
    ap.add_argument("--work", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    if a.one:  # child process: one configuration, JSON on the last stdout line
        import torch

        if not torch.cuda.is_available():
            torch.set_num_threads(1)  # CPU: one thread, so CPU-seconds measure work on a shared machine
        res = run_one(a.one, a.work / "model", a.work / "data", a.work / a.one, a.steps, a.micro, a.bf16)
        print(json.dumps(res))
        return

    import torch

    with tempfile.TemporaryDirectory(prefix="bench-train-") as tmp:
        work = Path(tmp)
        build_model(work / "model", a.hidden, a.layers, a.vocab)
        build_data(work / "data", a.micro * (a.steps + 1))
        results = []
        for name in CONFIGS:
            cmd = [sys.executable, __file__, "--one", name, "--work", str(work), "--steps", str(a.steps)]
            cmd += ["--micro", str(a.micro)] + (["--bf16"] if a.bf16 else [])
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                print(proc.stderr[-3000:], file=sys.stderr)
                raise SystemExit(f"{name} failed")
            results.append(json.loads(proc.stdout.strip().splitlines()[-1]))

    device = torch.cuda.get_device_name() if torch.cuda.is_available() else f"CPU ({os.cpu_count()} cores)"
    trl = next(r for r in results if r["config"] == "trl-dpo")
    print(
        f"\nmodel: Qwen2 hidden {a.hidden}, {a.layers} layers, vocab {a.vocab}; {a.micro} pairs/step; "
        f"{a.steps - 1} timed steps; {'bf16' if a.bf16 else 'fp32'}; {device}\n"
    )
    print("| config | tokens/s | × TRL | tokens/CPU-s | × TRL | s/step | peak MB | peak / TRL |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        print(
            f"| {r['config']} | {r['tokens_per_s']:.0f} | {r['tokens_per_s'] / trl['tokens_per_s']:.2f} | "
            f"{r['tokens_per_cpu_s']:.0f} | {r['tokens_per_cpu_s'] / trl['tokens_per_cpu_s']:.2f} | "
            f"{r['s_per_step']:.3f} | {r['peak_mb']:.0f} | {r['peak_mb'] / trl['peak_mb']:.2f} |"
        )
    pre = next(r for r in results if r["config"] == "dpo-precomputed")
    print(f"\nprecompute pass (once, cached on disk): {pre['precompute_s']:.2f} s incl. model load")
    if a.json:
        a.json.write_text(json.dumps({"device": device, "args": vars(a), "results": results}, default=str))


if __name__ == "__main__":
    main()
