"""Faults around a collection: a corrupt log line, a second writer, a killed collector with workers,
SIGTERM, and a backend that cannot start. Real CLI subprocesses and real signals."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from ts_helpers import as_foreground, collect_cmd, read_jsonl

HERE = Path(__file__).resolve().parent
DATA = ("sft.jsonl", "action_pairs.jsonl", "state_pairs.jsonl")
linux_only = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(HERE), e.get("PYTHONPATH", "")])
    return e


def slow_cmd(out: Path, *extra: str, limit: int = 60) -> list[str]:
    cmd = collect_cmd(out, "--policy-arg", "delay=0.01", *extra, limit=limit)
    cmd[cmd.index("noisy-expert")] = "ts_helpers:SlowPolicy"
    return cmd


def start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        cmd, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=as_foreground
    )


def wait_for_log(proc: subprocess.Popen, out: Path, n: int = 2) -> None:
    log = out / "collect" / "episodes.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and log.read_bytes().count(b"\n") >= n:
            return
        time.sleep(0.02)
    raise AssertionError(f"no episode was logged (exit {proc.poll()})")


def children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(x) for x in (task / "children").read_text().split()}
        except OSError:
            continue
    for k in list(out):
        out |= children(k)
    return out


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def test_resume_refuses_a_corrupt_log_line_and_touches_nothing(collection: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(collection, out)
    log = out / "collect" / "episodes.jsonl"
    recs = log.read_text().splitlines(keepends=True)
    recs[2] = '{"episode_id": "x", broken\n'  # a complete line that is not JSON (a disk error, an edit)
    log.write_text("".join(recs))
    sizes = {f: (out / f).stat().st_size for f in DATA}
    r = subprocess.run(collect_cmd(out, "--resume"), capture_output=True, text=True, timeout=120, env=env())
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "line 3 is corrupt" in lines[0] and "move it aside" in lines[0], r.stderr
    assert {f: (out / f).stat().st_size for f in DATA} == sizes  # no data file was cut
    assert log.read_text() == "".join(recs)


def test_a_second_collection_on_the_same_out_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    first = start(slow_cmd(out, limit=400))  # long enough to outlast both attempts; stopped below
    try:
        wait_for_log(first, out)
        for extra in ((), ("--resume",)):
            r = subprocess.run(slow_cmd(out, *extra), capture_output=True, text=True, timeout=120, env=env())
            assert r.returncode == 2, r.stderr
            assert len(r.stderr.strip().splitlines()) == 1
            assert f"in use by collect (pid {first.pid})" in r.stderr
        assert first.poll() is None, "the first collection ended before the second one was refused"
        first.send_signal(signal.SIGINT)
        assert first.wait(timeout=60) == 130
    finally:
        first.kill()
        first.communicate()
    ids = [x["episode_id"] for x in read_jsonl(out / "collect" / "episodes.jsonl")]
    assert ids and len(ids) == len(set(ids))


@linux_only
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killing_collect_with_workers_leaves_no_process_behind(tmp_path: Path, sig: int) -> None:
    out = tmp_path / "out"
    proc = start(slow_cmd(out, "--workers", "2", limit=400))
    try:
        wait_for_log(proc, out)
        kids = children(proc.pid)
        assert len(kids) >= 2, kids
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=60)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(alive(k) for k in kids):
            time.sleep(0.05)
        assert not [k for k in kids if alive(k)], "processes outlived the killed collection"
    finally:
        proc.kill()
    if sig == signal.SIGTERM:  # handled like Ctrl-C: exit 130, a resume hint, a summary marked interrupted
        assert proc.returncode == 130 and "--resume" in stderr  # hints go to stderr, tables to stdout
        summary = json.loads((out / "collect" / "summary.json").read_text())
        assert summary["interrupted"] and 0 < summary["n_episodes"] < 400


@pytest.mark.parametrize("workers", ["1", "2"])
def test_a_backend_that_cannot_start_fails_once_at_start_up(tmp_path: Path, workers: str) -> None:
    e = env()
    e.pop("VOTABENCH_ALFRED_DATA", None)
    cmd = collect_cmd(tmp_path / "out", "--backend", "ai2thor", "--workers", workers, limit=6)
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=e)
    assert r.returncode == 2, r.stdout + r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "cannot start episodes" in errors[0] and "ai2thor" in errors[0], r.stderr
    assert "Traceback" not in r.stderr
    assert read_jsonl(tmp_path / "out" / "collect" / "episodes.jsonl") == []  # no episode logged as failed
