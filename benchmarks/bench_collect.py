"""Tree-search collection speed: nodes expanded per second with the oracle judge, and the time split.

Runs the collector (noisy-expert policy, oracle judge, symbolic backend) on the first N train
episodes, side by side in one run: text observations in one process, text observations with W worker
processes, rendered image observations of the expanded nodes in one process, and the same with every
candidate rendered (``--render all``, what a judge that looks at images needs). Prints one Markdown
table and, with ``--json``, writes the numbers.

    python benchmarks/bench_collect.py --limit 200 --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def run(label: str, limit: int, workers: int, observation: str, render: str = "nodes") -> dict:
    from votabench_treesearch.config import SearchConfig
    from votabench_treesearch.search import TreeSearchCollector

    from votabench.data import load_episodes

    eps = load_episodes("train")[:limit]
    cfg = SearchConfig(observation=observation, render=render)  # type: ignore[arg-type]
    collector = TreeSearchCollector("noisy-expert", "oracle", config=cfg, workers=workers)
    with tempfile.TemporaryDirectory(prefix="bench-collect-") as d:
        t0 = time.perf_counter()
        s = collector.collect(eps, Path(d) / "out", split="train")
        wall = time.perf_counter() - t0
    ts = s["time_s"]
    return {
        "setting": label,
        "episodes": s["n_episodes"],
        "success_rate": s["success_rate"],
        "nodes": s["nodes"],
        "candidates": s["candidates"],
        "judge_calls": s["judge_calls"],
        "pairs": s["n_action_pairs"] + s["n_state_pairs"],
        "wall_s": wall,
        "nodes_per_s_wall": s["nodes"] / wall if wall else 0.0,
        "nodes_per_s_search": s["nodes_per_search_second"],
        "split": {
            k: ts[k] / ts["search"] if ts["search"] else 0.0 for k in ("env", "policy", "judge", "other")
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit", type=int, default=200, help="train episodes per setting")
    ap.add_argument("--workers", type=int, default=2, help="processes for the parallel setting")
    ap.add_argument("--no-image", action="store_true", help="skip the image-observation setting")
    ap.add_argument("--json", type=Path, help="also write the results here")
    a = ap.parse_args()
    if "VOTABENCH_HOME" not in os.environ:
        print("note: using the default VOTABENCH_HOME data cache", file=sys.stderr)

    rows = [run("text, 1 process", a.limit, 0, "text")]
    if a.workers > 1:
        rows.append(run(f"text, {a.workers} processes", a.limit, a.workers, "text"))
    if not a.no_image:
        rows.append(run("image, 1 process", a.limit, 0, "image"))
        rows.append(run("image, render all candidates, 1 process", a.limit, 0, "image", "all"))

    base = rows[0]["nodes_per_s_wall"]
    print(
        f"\nTree-search collection, first {a.limit} train episodes, noisy-expert policy, oracle judge "
        f"(K=5, T=0.8, tau=3.75); {os.cpu_count()} CPU(s)\n"
    )
    print(
        "| setting | episodes | found | nodes | judge calls | pairs | wall s | nodes/s (wall) | vs first "
        "| env | policy | judge | other |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        sp = r["split"]
        print(
            f"| {r['setting']} | {r['episodes']} | {100 * r['success_rate']:.1f}% | {r['nodes']} | "
            f"{r['judge_calls']} | {r['pairs']} | {r['wall_s']:.2f} | {r['nodes_per_s_wall']:.0f} | "
            f"{r['nodes_per_s_wall'] / base:.2f}x | {100 * sp['env']:.0f}% | {100 * sp['policy']:.0f}% | "
            f"{100 * sp['judge']:.0f}% | {100 * sp['other']:.0f}% |"
        )
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
