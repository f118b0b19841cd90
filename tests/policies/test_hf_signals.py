"""Ctrl-C, SIGTERM and abandoned calls during ``eval --policy hf`` (issue 21.10): exit 130 with the
records kept, never an abort.

A policy call left running in the runner's watchdog thread while the interpreter finalizes used to
abort the process inside torch (``terminate called without an active exception``, exit 134). These
run the real command on a real tiny checkpoint in a subprocess and send it real signals.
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

pytest.importorskip("torch", reason="the [hf] extra is not installed")
pytest.importorskip("transformers", reason="the [hf] extra is not installed")

ABORT = "terminate called"


def _eval(model: Path, out: Path, *extra: str) -> subprocess.Popen[str]:
    args = ["eval", "--policy", "hf", "--model", str(model), "--split", "seen", "--max-tokens", "48"]
    args += ["--out", str(out), "--no-progress", *extra]
    env = dict(os.environ, COLUMNS="200")
    return subprocess.Popen(
        [sys.executable, "-m", "votabench", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _records(out: Path) -> list[dict[str, object]]:
    f = out / "episodes.jsonl"
    if not f.exists():
        return []
    return [json.loads(x) for x in f.read_text().splitlines() if x.strip().endswith("}")]


@pytest.mark.parametrize(
    "signals",
    [(signal.SIGINT,), (signal.SIGTERM,), (signal.SIGINT, signal.SIGINT)],
    ids=["ctrl-c", "sigterm", "ctrl-c-twice"],
)
def test_a_signal_mid_run_exits_130_with_the_records_kept(
    tiny_text_path: Path, tmp_path: Path, signals: tuple[signal.Signals, ...]
) -> None:
    out = tmp_path / "run"
    proc = _eval(tiny_text_path, out, "--limit", "200", "--lanes", "2")
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and len(_records(out)) < 2 and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    for sig in signals:  # mid-run: the model is generating nearly all the time
        proc.send_signal(sig)
    _, err = proc.communicate(timeout=180)
    assert ABORT not in err and proc.returncode == 130, err
    assert "rerun with --resume" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and not summary["complete"]
    assert summary["n_episodes"] == len(_records(out)) >= 2


@pytest.mark.parametrize("workers", ["0", "2"], ids=["in-process", "worker-processes"])
def test_calls_abandoned_on_timeout_do_not_abort_the_exit(
    tiny_text_path: Path, tmp_path: Path, workers: str
) -> None:
    # Every call outlives a 1 ms step timeout: each is abandoned while the model generates, and the
    # command (or each worker process) ends while those threads are still inside torch.
    out = tmp_path / "run"
    args = ["--limit", "6", "--lanes", "1", "--step-timeout", "0.001", "--workers", workers]
    proc = _eval(tiny_text_path, out, *args)
    _, err = proc.communicate(timeout=180)
    assert ABORT not in err and proc.returncode == 0, err
    recs = _records(out)
    assert len(recs) == 6 and all(r["end_reason"] == "timeout" for r in recs)
    assert json.loads((out / "summary.json").read_text())["complete"]
