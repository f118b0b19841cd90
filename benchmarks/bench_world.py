"""Symbolic simulator speed, measured side by side in one run (results: docs/performance.md).

    python benchmarks/bench_world.py [--quick]

* steps/s of SymbolicBackend.step with text observations (describe() on every step), one core;
  the same with observation="none" for comparison;
* snapshot()+restore() vs copy.deepcopy of the same state (and of the backend);
* replay of every valid episode's upstream plan, and the project's expert (solve + execute) on all 1195
  valid episodes, cold (layouts built) and warm (layouts cached), with reset() cost on its own.
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import sys
import time

from rich.console import Console
from rich.table import Table

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.world.expert import solve


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def steps_per_second(episodes, rounds: int) -> dict[str, float]:
    """Best-of-rounds step throughput per observation mode, modes interleaved round by round."""
    backends = {m: SymbolicBackend(observation=m) for m in ("text", "none")}
    for be in backends.values():  # warm the layout cache: this measures step(), not layout sampling
        for e in episodes:
            be.initial_world(e, 0)
    best = dict.fromkeys(backends, 0.0)
    for _ in range(rounds):
        for mode, be in backends.items():
            total, elapsed = 0, 0.0
            for e in episodes:
                be.reset(e, 0)
                plan = e.expert_plan
                t = time.perf_counter()
                for s in plan:
                    be.step(s)
                elapsed += time.perf_counter() - t
                total += len(plan)
            best[mode] = max(best[mode], total / elapsed)
    return best


def snapshot_costs(episode, n: int) -> dict[str, float]:
    be = SymbolicBackend()
    be.reset(episode, 0)
    for s in episode.expert_plan[: len(episode.expert_plan) // 2]:
        be.step(s)
    state = be.state
    snap = be.snapshot()

    def snap_restore():
        for _ in range(n):
            be.restore(be.snapshot())

    def deep_state():
        for _ in range(n // 10):
            copy.deepcopy(state)

    mutable = [list(state.loc), list(state.bits), state.heated, state.cooled, state.cleaned, state.agent]

    def deep_arrays():
        for _ in range(n // 10):
            copy.deepcopy(mutable)

    t_sr = _best(snap_restore, 5) / n
    t_deep = _best(deep_state, 3) / (n // 10)
    t_arrays = _best(deep_arrays, 3) / (n // 10)
    be.restore(snap)
    return {"snapshot+restore": t_sr, "deepcopy(state)": t_deep, "deepcopy(arrays)": t_arrays}


def replay_all(episodes, warm: bool) -> dict[str, float]:
    be = SymbolicBackend(observation="none")
    if warm:
        for e in episodes:
            be.initial_world(e, 0)
    t = time.perf_counter()
    ok = 0
    for e in episodes:
        be.reset(e, 0)
        for s in e.expert_plan:
            be.step(s)
        ok += be.goal_satisfied()
    t_replay = time.perf_counter() - t
    be2 = SymbolicBackend(observation="none")
    if warm:
        for e in episodes:
            be2.initial_world(e, 0)
    t = time.perf_counter()
    ok2 = 0
    t_solve = 0.0
    for e in episodes:
        be2.reset(e, 0)
        t0 = time.perf_counter()
        plan = solve(be2.state, e)
        t_solve += time.perf_counter() - t0
        for s in plan:
            be2.step(s)
        ok2 += be2.goal_satisfied()
    t_expert = time.perf_counter() - t
    t = time.perf_counter()
    for e in episodes:
        be2.reset(e, 0)
    t_reset = time.perf_counter() - t
    return {
        "replay": t_replay,
        "replay_ok": ok,
        "expert": t_expert,
        "expert_ok": ok2,
        "solve": t_solve,
        "reset": t_reset,
    }


def _build_time(episodes) -> float:
    from votabench.data import load_scene
    from votabench.world.layout import build_world
    from votabench.world.rules import Rules

    rules = Rules()
    t = time.perf_counter()
    for e in episodes:
        build_world(e, load_scene(e.scene), 0, rules)
    return (time.perf_counter() - t) / len(episodes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer rounds (CI smoke run)")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    console = Console()
    valid = load_episodes("seen") + load_episodes("unseen")
    rounds = 1 if args.quick else 5
    sps = steps_per_second(valid, rounds)
    sps_text, sps_none = sps["text"], sps["none"]
    n_text = sum(len(e.expert_plan) for e in valid)
    snaps = snapshot_costs(valid[0], 2000 if args.quick else 20000)
    # best of a few runs: the development machine is shared, and a busy neighbour only ever slows us down
    cold = min(
        (replay_all(valid, warm=False) for _ in range(1 if args.quick else 3)), key=lambda r: r["replay"]
    )
    warm = min(
        (replay_all(valid, warm=True) for _ in range(1 if args.quick else 3)), key=lambda r: r["expert"]
    )

    build = min(_build_time(valid) for _ in range(1 if args.quick else 3))
    t = Table(
        title=f"Symbolic simulator ({platform.python_implementation()} {platform.python_version()}, "
        f"{platform.machine()}, one core)"
    )
    t.add_column("measure")
    t.add_column("value", justify="right")
    t.add_column("target", justify="right")
    t.add_row("steps/s, text observations", f"{sps_text:,.0f}", ">= 20,000")
    t.add_row("steps/s, no observation text", f"{sps_none:,.0f}", "")
    sr, dc = snaps["snapshot+restore"], snaps["deepcopy(state)"]
    t.add_row("snapshot + restore", f"{sr * 1e6:.2f} µs", "<= 20 µs")
    t.add_row("copy.deepcopy(state)", f"{dc * 1e6:.1f} µs", "")
    t.add_row("deepcopy / (snapshot+restore)", f"{dc / sr:.0f}x", ">= 50x")
    da = snaps["deepcopy(arrays)"]
    t.add_row("copy.deepcopy(mutable arrays only)", f"{da * 1e6:.1f} µs ({da / sr:.0f}x)", "")
    for label, r in (("cold (layouts built)", cold), ("warm (layouts cached)", warm)):
        t.add_row(
            f"replay upstream plans, 1195 episodes, {label}",
            f"{r['replay']:.2f} s  ({r['replay_ok']} ok)",
            "<= 2 s",
        )
        t.add_row(
            f"expert solve+execute, 1195 episodes, {label}",
            f"{r['expert']:.2f} s  ({r['expert_ok']} ok)",
            "<= 2 s",
        )
    t.add_row(
        "expert solve() alone, mean per episode", f"{warm['solve'] / len(valid) * 1e3:.3f} ms", "< 1 ms"
    )
    t.add_row("build_world (layout sampling), mean per episode", f"{build * 1e3:.3f} ms", "")
    t.add_row("reset() of a cached world, mean per episode", f"{warm['reset'] / len(valid) * 1e3:.3f} ms", "")
    console.print(t)
    console.print(
        f"({n_text:,} steps per round, best of {rounds} rounds per mode; {len(valid)} valid episodes; "
        f"load average {os.getloadavg()[0]:.1f})"
    )
    if sps_text < 20000 or sr > 20e-6 or dc / sr < 50 or warm["expert"] > 2 or cold["replay"] > 2:
        console.print("[yellow]a target was missed on this machine[/yellow]")
        sys.exit(1 if not args.quick else 0)


if __name__ == "__main__":
    main()
