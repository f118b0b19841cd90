"""Benchmark: the full seen + unseen expert evaluation, text observations, end to end in one process.

Measured side by side in one run:

* ``runner``: ``votabench.runner.Runner`` exactly as ``votabench eval --policy expert`` runs it (policy
  calls in the worker thread, run directory with fsync per episode, summary), for 1 and 32 lanes;
* ``bare loop``: the same episodes driven by ``EpisodeSession`` in a plain for-loop, no runner, no files:
  the floor the runner's bookkeeping is compared against.

Target: the full 1195-episode expert eval in <= 10 s. Usage: ``python benchmarks/bench_eval.py [--repeat N]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table


def bare_loop(episodes: list, policy_name: str = "expert") -> tuple[int, int, int]:
    """Every episode through EpisodeSession with the expert, one lane, no files; (successes, n, outputs)."""
    from votabench.backends.symbolic import SymbolicBackend
    from votabench.loop.session import EpisodeSession
    from votabench.policies.base import AgentInput, EpisodeView, Privileged, is_privileged
    from votabench.runner import make_policy

    policy = make_policy(policy_name)
    backend = SymbolicBackend(observation="text")
    ok = steps = 0
    for ep in episodes:
        s = EpisodeSession(backend, ep, seed=0)
        obs = s.reset()
        policy.reset([EpisodeView.of(ep)])
        priv = Privileged(ep, backend.state) if is_privileged(policy) else None
        while not s.finished:
            (out,) = policy.act([AgentInput(0, EpisodeView.of(ep), obs, list(s.history), priv)])
            obs = s.step(out).observation
        ok += s.success
        steps += s.n_outputs
    return ok, len(episodes), steps


def runner_eval(splits: tuple[str, ...], lanes: int, root: Path) -> tuple[int, int, int]:
    from votabench.runner import RunConfig, Runner

    ok = n = steps = 0
    for split in splits:
        cfg = RunConfig(policy="expert", split=split, lanes=lanes, observation="text")
        r = Runner(cfg, root / f"{split}-{lanes}", progress=False)
        res = r.run()
        ok += res.summary["n_success"]
        n += res.summary["n_episodes"]
        steps += sum(x.n_outputs for x in r.records)
    return ok, n, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per row; the best is reported")
    args = ap.parse_args()
    os.environ.setdefault(
        "VOTABENCH_SOURCE", str(Path(__file__).resolve().parents[2] / "shared" / "votabench-upstream")
    )

    t0 = time.perf_counter()
    from votabench.data import load_episodes

    episodes = load_episodes("seen") + load_episodes("unseen")
    load_s = time.perf_counter() - t0

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, fn in (
            ("bare loop (EpisodeSession, 1 lane, no files)", lambda i: bare_loop(episodes)),
            ("runner, 1 lane, run dir", lambda i: runner_eval(("seen", "unseen"), 1, Path(tmp) / f"a{i}")),
            ("runner, 32 lanes, run dir", lambda i: runner_eval(("seen", "unseen"), 32, Path(tmp) / f"b{i}")),
        ):
            best, cpu, res = float("inf"), float("inf"), None
            for i in range(args.repeat):
                t, c = time.perf_counter(), time.process_time()
                res = fn(i)
                best, cpu = min(best, time.perf_counter() - t), min(cpu, time.process_time() - c)
            rows.append((name, best, cpu, res))

    base, base_cpu = rows[0][1], rows[0][2]
    table = Table(
        title=f"Expert eval, seen + unseen ({len(episodes)} episodes), text obs, best of {args.repeat}"
    )
    for col in (
        "what",
        "wall s",
        "cpu s",
        "episodes/s (wall)",
        "planner outputs",
        "SR %",
        "wall vs bare",
        "cpu vs bare",
    ):
        table.add_column(col, justify="left" if col == "what" else "right")
    for name, secs, cpu, (ok, n, steps) in rows:
        table.add_row(
            name,
            f"{secs:.2f}",
            f"{cpu:.2f}",
            f"{n / secs:,.0f}",
            f"{steps:,}",
            f"{100 * ok / n:.2f}",
            f"{secs / base:.2f}x",
            f"{cpu / base_cpu:.2f}x",
        )
    console = Console(width=max(Console().width, 120))
    console.print(table)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    console.print(
        f"data load (built files): {load_s:.2f} s; {os.cpu_count()} CPUs, load average {load:.1f}; "
        "target: full eval <= 10 s"
    )


if __name__ == "__main__":
    main()
