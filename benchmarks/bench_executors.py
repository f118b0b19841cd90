"""Benchmark: the local executor against the Ray executor, side by side in one run, same episodes.

Two policies:

* ``expert``: the oracle planner, microseconds per step: what is measured is the Ray path's overhead
  (actor start, shipping episodes and records, the driver's writes), as seconds per episode;
* ``sleepy``: the upstream plan replayed with ``--delay`` seconds per policy call (a stand-in for a
  model server's latency): what Ray's actors buy when the policy, not the simulator, is the bottleneck.

Each runs with the local executor (one process, ``--lanes`` lanes) and with ``--executor ray``
(``--workers`` actors with ``--lanes`` lanes each) on a local Ray started once (``ray.init`` time is
reported apart). Usage: ``python benchmarks/bench_executors.py [--episodes 400] [--workers 2]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from votabench.policies.base import AgentInput, PolicyOutput


def _plan(i: AgentInput) -> list[str]:
    """The upstream plan, which the runner hands only to privileged policies (these are)."""
    return list(i.privileged.episode.expert_plan)


class Sleepy:
    """Replays the upstream plan, sleeping ``delay`` seconds per batched call (a model's latency)."""

    name = "sleepy"
    privileged = True  # it reads the plan

    def __init__(self, delay: float = 0.02) -> None:
        self.delay = float(delay)

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        time.sleep(self.delay)
        out = []
        for i in inputs:
            plan, n = _plan(i), len(i.history)
            out.append(PolicyOutput(step=plan[n] if n < len(plan) else "done"))
        return out


def one(cfg_kwargs: dict[str, Any], root: Path, tag: str) -> tuple[float, int]:
    from votabench.runner import RunConfig, Runner

    t0 = time.perf_counter()
    res = Runner(RunConfig(**cfg_kwargs), root / tag, progress=False).run()
    return time.perf_counter() - t0, res.summary["n_episodes"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--lanes", type=int, default=8)
    ap.add_argument("--delay", type=float, default=0.02)
    args = ap.parse_args()

    here = str(Path(__file__).resolve().parent)
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [here, os.environ.get("PYTHONPATH", "")]
    )  # actors import Sleepy
    sys.path.insert(0, here)
    import logging

    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=os.cpu_count(), include_dashboard=False, logging_level=logging.WARNING)
    init_s = time.perf_counter() - t0
    table = Table(
        title=f"local vs ray ({args.workers} actors), {args.episodes} seen episodes, {os.cpu_count()} CPUs"
    )
    for col in ("policy", "executor", "wall s", "episodes/s", "vs local", "overhead ms/episode"):
        table.add_column(col, justify="right")
    with tempfile.TemporaryDirectory() as tmp:
        for policy, extra in (
            ("expert", {}),
            ("bench_executors:Sleepy", {"policy_args": {"delay": args.delay}}),
        ):
            base = dict(policy=policy, split="seen", limit=args.episodes, lanes=args.lanes, **extra)
            local_s, n = one(base, Path(tmp), f"{policy}-local")
            cpus = max(0.1, (os.cpu_count() or 1) / args.workers)
            ray_kw = dict(base, executor="ray", ray_workers=args.workers, ray_cpus_per_worker=cpus)
            ray_s, n_ray = one(ray_kw, Path(tmp), f"{policy}-ray")
            assert n == n_ray == args.episodes
            name = policy.rsplit(":", 1)[-1]
            table.add_row(name, "local", f"{local_s:.2f}", f"{n / local_s:.1f}", "1.00x", "")
            table.add_row(
                name,
                "ray",
                f"{ray_s:.2f}",
                f"{n / ray_s:.1f}",
                f"{local_s / ray_s:.2f}x",
                f"{1000 * (ray_s - local_s) / n:+.2f}",
            )
    ray.shutdown()
    console = Console()
    console.print(table)
    console.print(f"ray.init (a local Ray, once per driver): {init_s:.1f} s, not in the walls above")


if __name__ == "__main__":
    main()
