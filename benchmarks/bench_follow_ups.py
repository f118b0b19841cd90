"""What the remap/regen follow-ups cost an ``hf`` eval, with the reference's token cap and a small one.

``votabench eval --policy hf`` on the first ``--limit`` seen episodes (8 lanes, sft prompts), once as the
reference protocol runs it (a follow-up answer may be ``max_tokens`` long) and once with
``follow_up_tokens`` set, alternated for ``--repeat`` rounds; prints wall and CPU time (minimum), steps,
steps rescued by a follow-up and the follow-up tokens generated. ``--model`` defaults to a tiny
random-weights Qwen2 built here (it never ends an answer: the worst case the cap is for).

    nice -n 10 python benchmarks/bench_follow_ups.py --limit 10 --max-tokens 48 --cap 8
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any


def run(model: str, limit: int, extra: dict[str, Any], out: Path, max_tokens: int) -> tuple[float, ...]:
    from votabench.runner import RunConfig, Runner

    args = {"model": model, "max_tokens": max_tokens, "prompt_mode": "sft", **extra}
    # No step timeout: one batched call of a real model on a shared CPU can run past the default 300 s.
    cfg = RunConfig(policy="hf", policy_args=args, limit=limit, lanes=8, step_timeout=None)
    t0, c0 = time.perf_counter(), time.process_time()
    runner = Runner(cfg, out, progress=False)
    runner.run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = [s for rec in runner.records for s in rec.steps]
    rescued = sum(1 for s in steps if s.policy_meta.get("retries") and s.policy_error is None)
    tokens = sum(x.get("new_tokens", 0) for s in steps for x in s.policy_meta.get("retries", []))
    return wall, cpu, len(steps), rescued, tokens


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="a checkpoint directory (default: a tiny random-weights Qwen2)")
    ap.add_argument("--limit", type=int, default=10)
    ap.add_argument("--max-tokens", type=int, default=48)
    ap.add_argument("--cap", type=int, default=8, help="follow_up_tokens of the capped runs")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    if args.model is None:
        from votabench_hf.tiny import build_tiny_text_model

        args.model = str(build_tiny_text_model(tmp / "tiny"))
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    variants = (("reference", {}), (f"follow_up_tokens={args.cap}", {"follow_up_tokens": args.cap}))
    rows: dict[str, list[tuple[float, ...]]] = {}
    for rnd in range(args.repeat):
        for label, extra in variants:
            out = tmp / f"{label}-{rnd}"
            rows.setdefault(label, []).append(run(args.model, args.limit, extra, out, args.max_tokens))
    print(f"{'variant':<22} {'wall s':>7} {'cpu s':>6} {'steps':>6} {'rescued':>8} {'follow-up tokens':>17}")
    for label, rs in rows.items():
        wall, cpu = min(r[0] for r in rs), min(r[1] for r in rs)
        _, _, steps, rescued, tokens = rs[0]
        print(f"{label:<22} {wall:>7.1f} {cpu:>6.1f} {steps:>6} {rescued:>8} {tokens:>17}")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
