"""``votabench eval`` and ``votabench list`` as a user runs them: real subprocesses, real signals."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def cli_env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), env.get("PYTHONPATH", "")])
    env["COLUMNS"] = "200"
    return env


def votabench(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "votabench", *args],
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=timeout,
    )


def lines(run_dir):
    return [json.loads(x) for x in (run_dir / "episodes.jsonl").read_text().splitlines() if x.strip()]


def test_eval_expert_prints_the_paper_table_and_writes_the_run(tmp_path):
    out = tmp_path / "run"
    p = votabench(
        "eval",
        "--policy",
        "expert",
        "--split",
        "unseen",
        "--types",
        "heat,cool",
        "--limit",
        "30",
        "--out",
        str(out),
        "--no-progress",
    )
    assert p.returncode == 0, p.stderr
    assert "Heat&Place" in p.stdout and "Overall" in p.stdout and "100.00" in p.stdout
    recs = lines(out)
    assert len(recs) == 30 and {r["type_label"] for r in recs} <= {"Heat & Place", "Cool & Place"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_episodes"] == 30 and summary["complete"]
    # ALFRED's goal-condition metrics beside SR and PL: every condition of every episode met
    assert (summary["gc"], summary["plw_gc"]) == (100.0, 100.0) and "PLW-GC" in p.stdout
    assert all(r["goal_conditions_met"] == r["goal_conditions_total"] >= 3 for r in recs)
    assert json.loads((out / "manifest.json").read_text())["config"]["types"] == [
        "Heat & Place",
        "Cool & Place",
    ]


def test_user_policy_class_and_forwarded_options(tmp_path):
    out = tmp_path / "user"
    p = votabench(
        "eval",
        "--policy",
        "userpolicies:FindFirstObject",
        "--split",
        "seen",
        "--limit",
        "5",
        "--model",
        "m1",
        "--temperature",
        "0.5",
        "--policy-arg",
        "api_key=sk-abc123",
        "--policy-arg",
        "depth=3",
        "--out",
        str(out),
        "--no-progress",
    )
    assert p.returncode == 0, p.stderr
    manifest = json.loads((out / "manifest.json").read_text())["config"]
    assert manifest["policy"] == "userpolicies:FindFirstObject"
    # The layout seed (0 when omitted) goes to every policy that takes one; **options takes anything.
    assert manifest["policy_args"] == {"model": "m1", "temperature": 0.5, "depth": 3, "seed": 0}
    assert "sk-abc123" not in (out / "manifest.json").read_text()
    assert all(r["steps"][0]["step"].startswith("find ") and r["n_outputs"] == 2 for r in lines(out))


def test_clear_errors(tmp_path):
    p = votabench("eval", "--policy", "nosuchpolicy", "--limit", "1", "--out", str(tmp_path / "x"))
    assert p.returncode == 2 and "unknown policy 'nosuchpolicy'" in p.stderr and "expert" in p.stderr
    p = votabench("eval", "--policy", "expert", "--model", "m", "--limit", "1", "--out", str(tmp_path / "y"))
    assert p.returncode == 2 and "does not take option(s) model" in p.stderr
    p = votabench("eval", "--policy", "expert", "--types", "juggle", "--out", str(tmp_path / "z"))
    assert p.returncode == 2 and "unknown task type" in p.stderr


N_RESUME = 30


def interrupted_then_resumed(tmp_path, sig):
    out = tmp_path / f"run-{sig.name}"
    args = ["eval", "--policy", "userpolicies:SlowReplay", "--policy-arg", "delay=0.02", "--split", "seen"]
    args += ["--limit", str(N_RESUME), "--lanes", "3", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "votabench", *args],
        env=cli_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    f = out / "episodes.jsonl"
    while time.monotonic() < deadline and not (f.exists() and len(f.read_bytes().splitlines()) >= 5):
        time.sleep(0.05)
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    if sig == signal.SIGINT:
        assert proc.returncode == 130
        summary = json.loads((out / "summary.json").read_text())
        assert summary["interrupted"] and not summary["complete"]
        assert summary["n_episodes"] == len(lines(out)) < N_RESUME
    else:
        assert proc.returncode == -signal.SIGKILL
        # A hard kill may leave half a record: simulate the worst case explicitly.
        with open(f, "a") as fh:
            fh.write('{"episode_id": "torn')
    p = votabench(*args, "--resume")
    assert p.returncode == 0, p.stderr
    assert "resumed:" in p.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["n_episodes"] == N_RESUME and not summary["interrupted"]
    return lines(out)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_killed_run_resumes_to_every_episode_exactly_once(tmp_path, sig):
    from votabench.runner import RunConfig, Runner

    recs = interrupted_then_resumed(tmp_path, sig)
    ids = [r["episode_id"] for r in recs]
    assert len(ids) == len(set(ids)) == N_RESUME
    # ... and with the results of an uninterrupted run.
    clean = Runner(RunConfig(policy="replay", split="seen", limit=N_RESUME), None, progress=False)
    clean.run()
    assert {r["episode_id"]: r["success"] for r in recs} == {r.episode_id: r.success for r in clean.records}


def test_workers_give_the_same_results(tmp_path):
    args = ["eval", "--policy", "random", "--seed", "5", "--split", "seen", "--limit", "24", "--no-progress"]
    a = votabench(*args, "--out", str(tmp_path / "a"))
    b = votabench(*args, "--workers", "2", "--out", str(tmp_path / "b"))
    assert a.returncode == 0 and b.returncode == 0, b.stderr

    def key(run):
        return {r["episode_id"]: [s["step"] for s in r["steps"]] + [r["success"]] for r in lines(run)}

    assert key(tmp_path / "a") == key(tmp_path / "b") and len(key(tmp_path / "a")) == 24


def test_list_shows_splits_types_policies_backends():
    p = votabench("list")
    assert p.returncode == 0, p.stderr
    for text in (
        "549",
        "646",
        "14529",
        "Heat & Place",
        "expert",
        "replay",
        "random",
        "scripted",
        "symbolic",
        "VoTaBench/Seen-v0",
        "Judges",
    ):
        assert text in p.stdout, text


def test_option_parsing(tmp_path):
    import typer

    from votabench.cli.eval import parse_policy_args
    from votabench.cli.selection import episode_ids, resolve_types

    assert resolve_types(["heat", "Cool & Place", "Stack&Place", "pick_clean_then_place_in_recep"]) == [
        "Heat & Place",
        "Cool & Place",
        "Stack & Place",
        "Clean & Place",
    ]
    with pytest.raises(typer.BadParameter, match="examine, pick, stack, clean, heat, cool"):
        resolve_types(["juggle"])
    assert parse_policy_args(["depth=3", "name=gpt", "flags=[1, 2]", "on=true", "url=http://x:1/v1"]) == {
        "depth": 3,
        "name": "gpt",
        "flags": [1, 2],
        "on": True,
        "url": "http://x:1/v1",
    }
    with pytest.raises(typer.BadParameter, match="key=value"):
        parse_policy_args(["novalue"])
    f = tmp_path / "ids.txt"
    f.write_text("a#0\n\nb#1\n")
    assert episode_ids(["x#0,y#2", f"@{f}"]) == ["x#0", "y#2", "a#0", "b#1"]
    with pytest.raises(typer.BadParameter, match=r"cannot read @.*no such file"):
        episode_ids([f"@{tmp_path / 'missing.txt'}"])
