"""Resumability (kill, torn writes), parallel workers and image files, against the reference collection."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from ts_helpers import LIMIT, as_foreground, collect_cmd, read_jsonl, run_collect

from votabench.runs.training_data import check_row

DATA = ("sft.jsonl", "action_pairs.jsonl", "state_pairs.jsonl")


def lines(p: Path) -> list[str]:
    return sorted(p.read_text().splitlines()) if p.exists() else []


def assert_same_data(a: Path, b: Path) -> None:
    for f in DATA:
        la, lb = lines(a / f), lines(b / f)
        assert la == lb, f"{f}: {len(la)} vs {len(lb)} rows"
    ids_a = [r["episode_id"] for r in read_jsonl(a / "collect" / "episodes.jsonl")]
    ids_b = [r["episode_id"] for r in read_jsonl(b / "collect" / "episodes.jsonl")]
    assert len(ids_b) == len(set(ids_b)), "an episode is recorded twice"
    assert sorted(ids_a) == sorted(ids_b)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["SIGKILL", "SIGINT"])
def test_killed_then_resumed_gives_every_episode_once(collection: Path, tmp_path: Path, sig: int) -> None:
    out = tmp_path / "out"
    log = out / "collect" / "episodes.jsonl"
    proc = subprocess.Popen(
        collect_cmd(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=as_foreground
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and log.read_text().count("\n") >= 3:
            break
        time.sleep(0.005)
    running = proc.poll() is None
    if running:
        os.kill(proc.pid, sig)
    _, stderr = proc.communicate(timeout=60)  # hints go to stderr, stdout keeps the summary table
    assert running, "the collection finished before it could be interrupted; raise LIMIT"
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and "--resume" in stderr
    n_before = len(read_jsonl(log))
    assert 0 < n_before < LIMIT

    r = run_collect(out, "--resume")
    assert f"{n_before} episode(s) already recorded" in r.stderr
    assert_same_data(collection, out)


def test_torn_writes_are_repaired_on_resume(collection: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(collection, out)
    log = out / "collect" / "episodes.jsonl"
    recs = log.read_text().splitlines(keepends=True)
    # A kill after the last two episodes wrote their rows but before their log lines were complete:
    # their rows stay in the data files, one log line is missing and the other is cut in half.
    log.write_text("".join(recs[:-2]) + recs[-1][: len(recs[-1]) // 2])
    run_collect(out, "--resume")
    assert_same_data(collection, out)
    assert log.read_text().endswith("\n")


def test_rerun_without_resume_refuses_and_changed_options_refuse(collection: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(collection, out)
    r = subprocess.run(collect_cmd(out), capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "--resume" in r.stderr
    r = subprocess.run(
        collect_cmd(out, "--resume", "--tau", "3"), capture_output=True, text=True, timeout=120
    )
    assert r.returncode != 0 and "cannot resume" in r.stderr and "tau (was 3.75, now 3.0)" in r.stderr


@pytest.mark.parametrize("workers", [1, 2])
def test_worker_processes_write_the_same_rows(collection: Path, tmp_path: Path, workers: int) -> None:
    # The reference collection ran in this process (--workers left out: 0, as in eval); --workers 1 is
    # one worker process, as in eval.
    assert json.loads((collection / "collect" / "summary.json").read_text())["workers"] == 0
    out = tmp_path / "out"
    run_collect(out, "--workers", str(workers))
    assert_same_data(collection, out)
    assert json.loads((out / "collect" / "summary.json").read_text())["workers"] == workers


def test_image_observations_are_saved_as_files(tmp_path: Path) -> None:
    out = tmp_path / "out"
    run_collect(out, "--observation", "image", limit=3)
    rows = [r for f in DATA for r in read_jsonl(out / f)]
    assert rows
    named = set()
    for row in rows:
        check_row(row, out)  # every image part has a file
        assert len(row["images"]) == 1
        named.update(row["images"])
    files = {str(p.relative_to(out)) for p in (out / "images").rglob("*.png")}
    assert named == files
    from PIL import Image

    with Image.open(out / sorted(files)[0]) as im:
        assert im.size[0] > 16 and im.size[1] > 16
    # The LLaMA-Factory export carries one <image> token per image path.
    lf = json.loads((out / "lf_action_dpo.json").read_text())
    assert lf and all(r["conversations"][0]["value"].count("<image>") == len(r["images"]) == 1 for r in lf)


def test_a_dead_worker_stops_the_run_without_recording_its_episodes(tmp_path: Path) -> None:
    from votabench_treesearch.search import TreeSearchCollector

    from votabench.data import load_episodes
    from votabench.errors import VotabenchError

    eps = load_episodes("train")[:8]
    coll = TreeSearchCollector(
        "ts_helpers:DyingPolicy", "oracle", policy_args={"die_on": eps[5].id}, workers=2
    )
    with pytest.raises(VotabenchError, match=r"worker process died.*rerun with resume=True"):
        coll.collect(eps, tmp_path / "out")
    recs = read_jsonl(tmp_path / "out" / "collect" / "episodes.jsonl")
    assert eps[5].id not in {r["episode_id"] for r in recs}
    assert all(r["status"] != "error" for r in recs)  # nothing recorded as failed: resume retries them
