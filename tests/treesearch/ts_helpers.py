"""Helpers of the tree-search tests: run the real `votabench collect` CLI and read what it wrote."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

# The acceptance run: `votabench collect --policy noisy-expert --judge oracle --split train
# --limit 200` (about 3 s on the 2-core machine), made once per session by the `collection` fixture;
# the kill, resume and worker tests repeat it and compare their data with it.
LIMIT = 200


def collect_cmd(out: Path, *extra: str, limit: int = LIMIT) -> list[str]:
    return [
        sys.executable,
        "-m",
        "votabench",
        "collect",
        "--policy",
        "noisy-expert",
        "--judge",
        "oracle",
        "--split",
        "train",
        "--limit",
        str(limit),
        "--out",
        str(out),
        *extra,
    ]


def as_foreground() -> None:
    """``preexec_fn`` of a collection that a test interrupts with SIGINT, as Ctrl-C interrupts one in a
    terminal: there the process's SIGINT is at its default. A shell without job control starts a background
    job (``pytest ... &`` in a script) with SIGINT ignored and every child inherits that, so Python installs
    no KeyboardInterrupt handler and a single-process collection would ignore the test's SIGINT."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_collect(out: Path, *extra: str, limit: int = LIMIT) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(collect_cmd(out, *extra, limit=limit), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"collect failed:\n{r.stdout}\n{r.stderr}"
    return r


def read_jsonl(p: Path) -> list[dict]:
    if not p.exists():
        return []
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]


class DyingPolicy:
    """A sampling policy whose process dies on one episode (as an out-of-memory kill would)."""

    name = "dying"
    privileged = True  # it wraps the noisy expert, which reads the true state

    def __init__(self, die_on: str = "", **kw: object) -> None:
        from votabench_treesearch.builtin import NoisyExpertPolicy

        self.die_on, self.inner = die_on, NoisyExpertPolicy()

    def reset(self, episodes: list) -> None:
        if any(e.id == self.die_on for e in episodes):
            import os

            os._exit(1)

    def act(self, inputs: list) -> list:
        return self.inner.act(inputs)

    def sample(self, inp: object, k: int, temperature: float) -> list:
        return self.inner.sample(inp, k, temperature)


class SlowPolicy:
    """The noisy expert with a delay per sample call, so that a test can act while a collection runs."""

    name = "slow"
    privileged = True  # it wraps the noisy expert, which reads the true state

    def __init__(self, delay: float = 0.01, **kw: object) -> None:
        from votabench_treesearch.builtin import NoisyExpertPolicy

        self.delay, self.inner = float(delay), NoisyExpertPolicy()

    def reset(self, episodes: list) -> None:
        return None

    def act(self, inputs: list) -> list:
        return self.inner.act(inputs)

    def sample(self, inp: object, k: int, temperature: float) -> list:
        import time

        time.sleep(self.delay)
        return self.inner.sample(inp, k, temperature)
