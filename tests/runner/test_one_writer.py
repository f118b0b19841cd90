"""One writer per run directory, workers that die with their parent, SIGTERM handled like Ctrl-C.

Real subprocesses and real signals: a second ``eval`` on a busy ``--out`` is refused naming the holder,
and killing ``eval --workers 2`` leaves no process behind (workers, resource tracker).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_eval_cli import cli_env, lines, votabench

from votabench.runs.rundir_lock import dir_lock

linux_only = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")


def slow_eval_args(out: Path, *extra: str, limit: int = 40) -> list[str]:
    args = ["eval", "--policy", "userpolicies:SlowReplay", "--policy-arg", "delay=0.03", "--split", "seen"]
    return [*args, "--limit", str(limit), "--lanes", "2", "--out", str(out), "--no-progress", *extra]


def start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "votabench", *args],
        env=cli_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for_records(proc: subprocess.Popen, out: Path, n: int = 2) -> None:
    f = out / "episodes.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if f.exists() and f.read_bytes().count(b"\n") >= n:
            return
        time.sleep(0.02)
    raise AssertionError(f"no records appeared (exit {proc.poll()}): {proc.stderr and proc.stderr.read()}")


def children(pid: int) -> set[int]:
    """Child pids of ``pid``, and theirs (Linux: /proc/PID/task/*/children)."""
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids = {int(x) for x in (task / "children").read_text().split()}
        except OSError:
            continue
        out |= kids
    for k in list(out):
        out |= children(k)
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"  # a zombie has exited (and waits for a reaper that may never come in a container)


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    out = tmp_path / "run"
    first = start(slow_eval_args(out, limit=300))  # long enough to outlast both attempts; stopped below
    try:
        wait_for_records(first, out)
        for extra in ((), ("--resume",)):
            second = votabench(*slow_eval_args(out, *extra, limit=300))
            assert second.returncode == 2, second.stderr
            msg = second.stderr.strip().splitlines()
            assert len(msg) == 1 and f"in use by eval (pid {first.pid})" in msg[0], second.stderr
        assert first.poll() is None, "the first run ended before the second one was refused"
        first.send_signal(signal.SIGINT)
        assert first.wait(timeout=60) == 130
    finally:
        first.kill()
        first.communicate()
    ids = [r["episode_id"] for r in lines(out)]
    assert ids and len(ids) == len(set(ids))
    # Once the holder is gone, the directory is free again (its stale .lock locks nothing).
    with dir_lock(out, "eval"):
        pass


def test_the_lock_is_held_by_the_process_not_the_file(tmp_path):
    (tmp_path / ".lock").write_text("999999 eval\n")  # left by a killed run: locks nothing
    with dir_lock(tmp_path, "eval"):
        assert (tmp_path / ".lock").read_text() == f"{os.getpid()} eval\n"
        code = f"from votabench.runs.rundir_lock import dir_lock\nwith dir_lock({str(tmp_path)!r}, 'x'): pass"
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=cli_env())
        assert p.returncode == 1 and f"in use by eval (pid {os.getpid()})" in p.stderr
    with dir_lock(tmp_path, "collect"):
        pass
    (tmp_path / "afile").write_text("")
    with (
        pytest.raises(OSError),  # a file in the way: the CLI words it as one line naming the path
        dir_lock(tmp_path / "afile", "eval"),
    ):
        pass


@linux_only
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killing_eval_with_workers_leaves_no_process_behind(tmp_path, sig):
    out = tmp_path / "run"
    proc = start(slow_eval_args(out, "--workers", "2", limit=300))
    try:
        wait_for_records(proc, out)
        kids = children(proc.pid)
        assert len(kids) >= 2, kids  # two workers (and the resource tracker)
        proc.send_signal(sig)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(alive(k) for k in kids):
            time.sleep(0.05)
        assert not [k for k in kids if alive(k)], "processes outlived the killed eval"
    finally:
        proc.kill()
        _, err = proc.communicate()
    if sig == signal.SIGTERM:  # handled like Ctrl-C: a consistent, resumable directory
        assert proc.returncode == 130, err
        assert "--resume" in err
        summary = json.loads((out / "summary.json").read_text())
        assert summary["interrupted"] and summary["n_episodes"] == len(lines(out)) < 300


@linux_only
def test_a_worker_killed_mid_run_leaves_retryable_episodes_that_resume_redoes(tmp_path):
    out = tmp_path / "run"
    args = slow_eval_args(out, "--workers", "2", limit=40)
    proc = start(args)
    try:
        wait_for_records(proc, out, n=4)
        workers = [k for k in children(proc.pid) if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]
        assert len(workers) == 2, workers
        os.kill(workers[0], signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 3, err  # finished, but incomplete: the dead worker's episodes are to redo
    assert "infrastructure errors" in err and "--resume" in err
    recs = lines(out)
    died = [r for r in recs if r["error_kind"] == "infra"]
    assert died and all("worker process" in r["error"] and "-9" in r["error"] for r in died)
    assert len(recs) == 40 and not json.loads((out / "summary.json").read_text())["complete"]

    again = votabench(*args, "--resume")
    assert again.returncode == 0, again.stderr
    assert f"retried: {len(died)} episodes" in again.stderr
    recs = lines(out)
    assert len(recs) == len({r["episode_id"] for r in recs}) == 40 and not any(r["error"] for r in recs)
