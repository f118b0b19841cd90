"""Fault injection: kill and resume evaluations and collections many times, and race two writers.

Each run starts a real ``votabench eval`` or ``votabench collect`` (one process, or ``--workers 2``),
sends it SIGINT, SIGTERM or SIGKILL at a random moment (up to three times, resuming in between), then
resumes it to the end and checks the result against an uninterrupted reference run: every selected
episode recorded exactly once, with the reference's results (eval: success and outputs per episode;
collect: the same data rows). After each kill it checks that no child process (worker, resource
tracker) outlived the killed one. Two-writer runs start a second run and a ``--resume`` on the same
``--out`` while the first is running: both must be refused. Prints one Markdown table.

    .venv/bin/python benchmarks/fault_injection.py --runs 30 --writers 6 --seed 0

Policies with a small delay per call make the runs last long enough to be interrupted; they live in
this file and reach the subprocesses through PYTHONPATH.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DATA_FILES = ("sft.jsonl", "action_pairs.jsonl", "state_pairs.jsonl")
EVAL_LIMIT, COLLECT_LIMIT = 40, 30
_RUN_NUMBER = itertools.count()  # each run gets its own --out


# ------------------------------------------------------------------------ policies of the subprocesses
class SlowReplay:
    """The upstream plan, one small delay per batched call."""

    name = "slow-replay"
    privileged = True  # it reads the episode's upstream plan

    def __init__(self, delay: float = 0.01) -> None:
        self.delay = float(delay)

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[Any]) -> list[Any]:
        from votabench.policies.base import PolicyOutput

        time.sleep(self.delay)
        out = []
        for i in inputs:
            plan, n = i.privileged.episode.expert_plan, len(i.history)
            out.append(PolicyOutput(step=plan[n] if n < len(plan) else "done"))
        return out


class SlowNoisy:
    """The collector's noisy expert, one small delay per sample call."""

    name = "slow-noisy"
    privileged = True  # it wraps the noisy expert, which reads the true state

    def __init__(self, delay: float = 0.005, **kw: Any) -> None:
        from votabench_treesearch.builtin import NoisyExpertPolicy

        self.delay, self.inner = float(delay), NoisyExpertPolicy(**kw)

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[Any]) -> list[Any]:
        return self.inner.act(inputs)

    def sample(self, inp: Any, k: int, temperature: float) -> list[Any]:
        time.sleep(self.delay)
        return self.inner.sample(inp, k, temperature)


# ----------------------------------------------------------------------------------------- commands
def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(HERE), str(REPO), str(REPO / "plugins"), e.get("PYTHONPATH", "")])
    e["COLUMNS"] = "200"
    return e


def command(kind: str, out: Path, resume: bool = False, slow: float = 1.0) -> list[str]:
    """The CLI command of a run; ``slow`` scales the policies' delays (the results do not depend on it)."""
    base = [sys.executable, "-m", "votabench"]
    workers = ["--workers", "2"] if kind.endswith("-w2") else []
    if kind.startswith("eval"):
        args = ["eval", "--policy", "fault_injection:SlowReplay", "--split", "seen"]
        args += ["--limit", str(EVAL_LIMIT), "--lanes", "4", "--no-progress"]
        args += ["--policy-arg", f"delay={0.01 * slow:g}", *workers]
    else:
        args = ["collect", "--policy", "fault_injection:SlowNoisy", "--judge", "oracle", "--split", "train"]
        args += ["--limit", str(COLLECT_LIMIT), "--no-llamafactory"]
        args += ["--policy-arg", f"delay={0.005 * slow:g}", *workers]
    return [*base, *args, "--out", str(out), *(["--resume"] if resume else [])]


def log_path(kind: str, out: Path) -> Path:
    return out / "episodes.jsonl" if kind.startswith("eval") else out / "collect" / "episodes.jsonl"


def records(kind: str, out: Path) -> list[dict[str, Any]]:
    p = log_path(kind, out)
    if not p.exists():
        return []
    return [json.loads(x) for x in p.read_text().splitlines() if x.strip()]


def fingerprint(kind: str, out: Path) -> Any:
    """What must equal the uninterrupted run: per-episode results (eval) or the data rows (collect)."""
    if kind.startswith("eval"):
        return sorted((r["episode_id"], r["success"], r["n_outputs"]) for r in records(kind, out))
    return {f: sorted((out / f).read_text().splitlines()) if (out / f).exists() else [] for f in DATA_FILES}


def children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found |= {int(x) for x in (task / "children").read_text().split()}
        except OSError:
            continue
    for k in list(found):
        found |= children(k)
    return found


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def start(cmd: list[str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(cmd, env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


# ---------------------------------------------------------------------------------------------- runs
@dataclass
class Tally:
    runs: int = 0
    interruptions: int = 0
    resumes: int = 0
    lost: int = 0
    duplicated: int = 0
    wrong: int = 0
    orphans: int = 0
    refused: int = 0
    accepted: int = 0  # a second writer that ran while the first was running (must be 0)
    missed: int = 0  # the first run had finished before the second one tried: no race happened
    failures: list[str] = field(default_factory=list)


def check(kind: str, out: Path, reference: Any, expected: set[str], t: Tally) -> None:
    ids = [r["episode_id"] for r in records(kind, out)]
    t.lost += len(expected - set(ids))
    t.duplicated += len(ids) - len(set(ids))
    if fingerprint(kind, out) != reference:
        t.wrong += 1


def finished(kind: str, out: Path) -> bool:
    p = out / "summary.json" if kind.startswith("eval") else out / "collect" / "summary.json"
    try:
        s = json.loads(p.read_text())
    except (OSError, ValueError):
        return False
    return bool(s.get("complete")) if kind.startswith("eval") else s.get("n_episodes") == COLLECT_LIMIT


def interrupt(kind: str, out: Path, sig: signal.Signals, rng: random.Random, t: Tally, resume: bool) -> None:
    proc = start(command(kind, out, resume))
    time.sleep(rng.uniform(0.5, 3.5))
    kids = children(proc.pid) if Path("/proc/self/task").is_dir() else set()
    log = log_path(kind, out)
    started = log.exists() and log.stat().st_size > 0
    if proc.poll() is None:
        proc.send_signal(sig)
        t.interruptions += 1
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        t.failures.append(f"{kind} {sig.name}: did not stop within 120 s")
    # SIGINT and SIGTERM stop a run cleanly (exit 130). They kill the process outright only before the
    # run has started (imports) or after it has ended (printing the table): never in between.
    died = proc.returncode in (-signal.SIGINT, -signal.SIGTERM)
    if died and started and not finished(kind, out):
        t.failures.append(f"{kind} {sig.name}: killed by the signal in the middle of the run")
    elif proc.returncode not in (0, 130, -signal.SIGKILL) and not died:
        t.failures.append(f"{kind} {sig.name}: exit {proc.returncode}: {err.decode()[-300:]}")
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(alive(k) for k in kids):
        time.sleep(0.05)
    left = [k for k in kids if alive(k)]
    t.orphans += len(left)
    for k in left:  # do not leave them running after counting them
        os.kill(k, signal.SIGKILL)


def kill_resume_run(kind: str, sig: signal.Signals, rng: random.Random, tmp: Path, ref: Any, ids: set[str],
                    t: Tally) -> None:  # fmt: skip
    out = tmp / f"run-{next(_RUN_NUMBER)}"
    t.runs += 1
    for n in range(rng.randint(1, 3)):
        interrupt(kind, out, sig, rng, t, resume=n > 0)
    p = subprocess.run(command(kind, out, resume=True), env=env(), capture_output=True, timeout=600)
    t.resumes += 1
    if p.returncode != 0:
        t.failures.append(f"{kind} {sig.name}: final resume exit {p.returncode}: {p.stderr.decode()[-300:]}")
    check(kind, out, ref, ids, t)


def two_writer_run(kind: str, tmp: Path, ref: Any, ids: set[str], t: Tally) -> None:
    out = tmp / f"writers-{next(_RUN_NUMBER)}"
    t.runs += 1
    slow = 6.0  # the first run must outlast the start of the other two
    first = start(command(kind, out, slow=slow))
    log = log_path(kind, out)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and first.poll() is None and not (log.exists() and log.stat().st_size):
        time.sleep(0.02)
    others = [start(command(kind, out, slow=slow)), start(command(kind, out, resume=True, slow=slow))]
    for p in others:
        _, err = p.communicate(timeout=600)
        if p.returncode == 2 and b"in use by" in err:
            t.refused += 1
        elif first.poll() is not None:
            t.missed += 1
        else:
            t.accepted += 1
            t.failures.append(f"{kind} second writer: exit {p.returncode}: {err.decode()[-300:]}")
    first.communicate(timeout=600)
    if first.returncode != 0:
        t.failures.append(f"{kind} first writer: exit {first.returncode}")
    check(kind, out, ref, ids, t)


def reference(kind: str, tmp: Path) -> tuple[Any, set[str]]:
    out = tmp / f"reference-{kind}"
    p = subprocess.run(command(kind, out), env=env(), capture_output=True, timeout=600)
    if p.returncode != 0:
        raise SystemExit(f"reference {kind} run failed: {p.stderr.decode()[-500:]}")
    recs = records(kind, out)
    # A reference whose episodes all crashed would be matched by resumed runs that crash alike.
    crashed = [r["episode_id"] for r in recs if r.get("error")]
    if not recs or crashed or (kind.startswith("eval") and not any(r["success"] for r in recs)):
        why = f"{len(recs)} records, {len(crashed)} crashed"
        raise SystemExit(f"reference {kind} run is not a clean run: {why}")
    return fingerprint(kind, out), {r["episode_id"] for r in recs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=30, help="kill/resume runs (spread over the scenarios)")
    ap.add_argument("--writers", type=int, default=6, help="two-writer runs")
    ap.add_argument("--seed", type=int, default=0, help="seed of the scenario and timing choices")
    ap.add_argument("--json", type=Path, help="also write the counts here")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    kinds = ("eval", "eval-w2", "collect", "collect-w2")
    sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
    tallies: dict[str, Tally] = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fault-injection-") as d:
        tmp = Path(d)
        refs = {k: reference(k, tmp) for k in ("eval", "collect")}
        for i in range(a.runs):
            kind, sig = kinds[i % len(kinds)], sigs[(i // len(kinds)) % len(sigs)]
            t = tallies.setdefault(f"{kind} {sig.name}", Tally())
            kill_resume_run(kind, sig, rng, tmp, *refs[kind.split("-")[0]], t)
        for i in range(a.writers):
            kind = kinds[i % len(kinds)]
            two_writer_run(
                kind, tmp, *refs[kind.split("-")[0]], tallies.setdefault(f"{kind} two writers", Tally())
            )
    cols = ("runs", "interruptions", "resumes", "lost", "duplicated", "wrong", "orphans")
    cols += ("refused", "accepted", "missed")
    total = Counter()
    print("| scenario | " + " | ".join(cols) + " |")
    print("| --- |" + " ---: |" * len(cols))
    for name, t in tallies.items():
        row = {c: getattr(t, c) for c in cols}
        total.update(row)
        print(f"| {name} | " + " | ".join(str(row[c]) for c in cols) + " |")
    print("| **total** | " + " | ".join(f"**{total[c]}**" for c in cols) + " |")
    failures = [f for t in tallies.values() for f in t.failures]
    print(f"\n{time.perf_counter() - t0:.0f} s; lost, duplicated, wrong, orphans and accepted must be 0.")
    for f in failures:
        print("FAILURE:", f)
    if a.json:
        a.json.write_text(
            json.dumps({n: {c: getattr(t, c) for c in cols} for n, t in tallies.items()}, indent=2)
        )
    bad = sum(total[c] for c in ("lost", "duplicated", "wrong", "orphans", "accepted")) + len(failures)
    raise SystemExit(1 if bad else 0)


if __name__ == "__main__":
    main()
