"""`votabench submit` builds a submission from real run directories; bad run directories are refused."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.leaderboard.checks import validate
from votabench.leaderboard.submission import Submission, SubmissionError, load_submission
from votabench.leaderboard.verify import verify
from votabench.runner import RunConfig, Runner
from votabench.runs.records import EpisodeRecord


@pytest.fixture(scope="module")
def replay_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A full seen-split run of the `replay` policy (upstream expert plans, open loop)."""
    out = tmp_path_factory.mktemp("runs") / "replay-seen"
    Runner(RunConfig(policy="replay", split="seen"), out, progress=False).run()
    return out


def test_submit_builds_a_valid_verifiable_submission(replay_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "sub.json"
    res = CliRunner().invoke(
        app,
        [
            "submit",
            str(replay_run),
            "--name",
            "test-replay",
            "--model",
            "replay",
            "--method",
            "open loop",
            "--out",
            str(out),
            "--baseline",  # replay is privileged: a reference point, never a model row
            "--verify",
        ],
    )
    assert res.exit_code == 0, res.output
    assert f"wrote {out}" in res.output and f"ok   {out}: 549 episodes re-executed" in res.output
    sub = load_submission(out)
    assert sub.label == "replay + open loop" and sub.source == "reproduced"
    summary = json.loads((replay_run / "summary.json").read_text())
    seen = sub.splits["seen"]
    assert (seen.overall.n, seen.overall.n_success) == (summary["n_episodes"], summary["n_success"])
    assert seen.overall.sr == pytest.approx(summary["sr"], abs=1e-12)
    assert seen.overall.pl == pytest.approx(summary["pl"], abs=1e-12)
    for label, t in summary["by_type"].items():
        assert seen.by_type[label].n_success == t["n_success"]
    # The sequences are the records' step texts, in split order, with seeds and outcomes.
    records = [EpisodeRecord.model_validate_json(line) for line in (replay_run / "episodes.jsonl").open()]
    by_id = {r.episode_id: r for r in records}
    for ep in seen.episodes or ():
        rec = by_id[ep.id]
        assert ep.steps == [s.step for s in rec.steps] and ep.seed == rec.seed and ep.success == rec.success
    assert sub.provenance is not None and sub.provenance.data["sources_digest"]
    assert "episodes_sha256.seen" in sub.provenance.data
    assert sub.provenance.rule_flags is not None and sub.provenance.rule_flags["pl_length"] == "executed"
    assert validate(sub).ok and verify(sub).ok
    # Refuses to overwrite.
    again = CliRunner().invoke(
        app, ["submit", str(replay_run), "--name", "test-replay", "--out", str(out), "--baseline"]
    )
    assert again.exit_code != 0 and "exists; pass --force" in str(again.exception or again.output)


def test_partial_runs_are_refused(tmp_path: Path) -> None:
    out = tmp_path / "partial"
    Runner(RunConfig(policy="replay", split="unseen", limit=5), out, progress=False).run()
    from votabench.leaderboard.submit import build_submission

    with pytest.raises(SubmissionError, match="the run covers 5 of the 646 unseen episodes"):
        build_submission([out], name="partial")


def test_runs_must_share_their_settings(replay_run: Path, tmp_path: Path) -> None:
    from votabench.leaderboard.submit import build_submission

    with pytest.raises(SubmissionError, match="a second run of the seen split"):
        build_submission([replay_run, replay_run], name="twice")
    other = tmp_path / "other"
    shutil.copytree(replay_run, other)
    manifest = json.loads((other / "manifest.json").read_text())
    manifest["config"].update(split="unseen", seed=7)
    (other / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(SubmissionError, match=r"seed = 7, but .* has 0; one row, one setting"):
        build_submission([replay_run, other], name="mixed")


def test_inconsistent_or_broken_run_dirs(replay_run: Path, tmp_path: Path) -> None:
    from votabench.leaderboard.submit import build_submission

    with pytest.raises(
        SubmissionError, match=r"episodes.jsonl not found: is .* a run directory from `votabench eval`"
    ):
        build_submission([tmp_path], name="x")
    edited = tmp_path / "edited"
    shutil.copytree(replay_run, edited)
    summary = json.loads((edited / "summary.json").read_text())
    summary["n_success"] += 1
    (edited / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(SubmissionError, match=r"summary.json: n_success = .* but episodes.jsonl gives"):
        build_submission([edited], name="x")
    with (edited / "episodes.jsonl").open("a") as fh:
        fh.write('{"episode_id": "x"}\n')
    with pytest.raises(SubmissionError, match=r"episodes.jsonl:550: not a valid episode record"):
        build_submission([edited], name="x")


# ------------------------------------------------------------- 16.12 what submit publishes of the options
SECRET_ARGS: dict[str, object] = {
    "model": "gpt-test",
    "temperature": 0.0,
    "max_tokens": 64,
    "prompt_mode": "icl",
    "concurrency": 4,
    "base_url": "http://user:SECRET1@llm.internal:8000/v1?key=SECRET2",
    "system_prompt": "You are a planner. Key: SECRET3",
    "extra_body": {"api_token": "SECRET4", "top_k": 20},
    "api_key_env": "MY_PROVIDER_KEY",
    "headers": {"X-Auth": "SECRET5"},
}


def test_submit_publishes_an_allow_list_of_options(replay_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(replay_run, run)
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["config"]["policy_args"] = SECRET_ARGS
    (run / "manifest.json").write_text(json.dumps(manifest))
    out = tmp_path / "sub.json"
    res = CliRunner().invoke(
        app, ["submit", str(run), "--name", "secretive", "--out", str(out), "--baseline"]
    )
    assert res.exit_code == 0, res.output
    text = out.read_text()
    assert "SECRET" not in text and "llm.internal" not in text and "MY_PROVIDER_KEY" not in text
    sub = load_submission(out)
    assert sub.provenance is not None
    public = {
        "model": "gpt-test",
        "temperature": 0.0,
        "max_tokens": 64,
        "prompt_mode": "icl",
        "concurrency": 4,
    }
    assert sub.provenance.policy_args == public
    assert sub.provenance.withheld_options == [
        "api_key_env",
        "base_url",
        "extra_body",
        "headers",
        "system_prompt",
    ]
    assert {k: v for k, v in sub.settings.items() if k not in ("observation", "rules")} == public
    assert sub.model == "gpt-test" and sub.method == "icl"


def test_urls_in_published_options_are_redacted() -> None:
    from votabench.leaderboard.submit import public_policy_args

    public, withheld = public_policy_args(
        {"model": "https://me:SECRET@hub.example/m?token=SECRET", "seed": 3}
    )
    assert public == {"model": "https://***@hub.example/m?token=***", "seed": 3} and withheld == []
    public, withheld = public_policy_args({"model": "sk-abcdefSECRET", "temperature": "0.7"})
    assert public == {"temperature": "0.7"} and withheld == ["model"]


def test_a_local_model_path_is_published_as_its_name(tmp_path, monkeypatch) -> None:
    from votabench.leaderboard.submit import public_policy_args

    def published(model: str) -> str:
        return public_policy_args({"model": model})[0]["model"]

    gguf = "SmolLM2-135M-Instruct.Q4_1.gguf"
    assert published(f"/home/alice/models/{gguf}") == gguf
    assert published("~/ckpt/d2po-final/") == "d2po-final" and published("./runs/sft") == "sft"
    assert published("Qwen/Qwen2-VL-7B-Instruct") == "Qwen/Qwen2-VL-7B-Instruct"  # a hub id
    monkeypatch.chdir(tmp_path)
    (tmp_path / "org" / "ckpt").mkdir(parents=True)
    assert published("org/ckpt") == "ckpt"  # relative, and there: a local folder


# ---------------------------------------------------------------------- 11.7 a partial run is not final
@pytest.fixture(scope="module")
def interrupted_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A seen-split replay run stopped (as Ctrl-C does) after about 100 episodes."""
    out = tmp_path_factory.mktemp("runs") / "interrupted"

    def stop_soon(_: EpisodeRecord) -> None:
        if len(runner.records) >= 100:
            runner.stop()

    runner = Runner(RunConfig(policy="replay", split="seen"), out, progress=False, on_record=stop_soon)
    result = runner.run()
    assert result.interrupted and 100 <= result.summary["n_episodes"] < 549
    return out


def _n_recorded(run: Path) -> int:
    return len((run / "episodes.jsonl").read_text().splitlines())


def test_submit_refuses_an_interrupted_run_in_one_line(interrupted_run: Path, tmp_path: Path) -> None:
    import subprocess
    import sys

    n = _n_recorded(interrupted_run)
    out = tmp_path / "sub.json"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "votabench",
            "submit",
            str(interrupted_run),
            "--name",
            "part",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert res.returncode == 2 and not out.exists(), res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert lines[0] == (
        f"error: {interrupted_run}: a partial run (interrupted; {n} of the 549 seen episodes recorded): "
        "finish it with `votabench eval --resume`, or pass --allow-partial to submit it marked partial"
    )


def test_summary_marked_interrupted_is_refused_even_when_complete(replay_run: Path, tmp_path: Path) -> None:
    from votabench.leaderboard.submit import build_submission

    run = tmp_path / "run"
    shutil.copytree(replay_run, run)
    summary = json.loads((run / "summary.json").read_text())
    summary["interrupted"] = True
    (run / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(SubmissionError, match=r"a partial run \(interrupted; 549 of the 549 seen episodes"):
        build_submission([run], name="x")


def test_allow_partial_marks_the_row(interrupted_run: Path, tmp_path: Path) -> None:
    n = _n_recorded(interrupted_run)
    site = tmp_path / "leaderboard"
    (site / "submissions").mkdir(parents=True)
    shutil.copy(
        Path(__file__).parents[2] / "leaderboard" / "submissions" / "paper-gpt-4o.json", site / "submissions"
    )
    out = site / "submissions" / "part.json"
    res = CliRunner().invoke(
        app,
        [
            "submit",
            str(interrupted_run),
            *("--name", "part", "--out", str(out), "--allow-partial", "--baseline", "--verify"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert f"marked partial: seen covers {n} of 549 episodes (shown so on the leaderboard)" in res.output
    sub = load_submission(out)
    assert sub.partial and sub.splits["seen"].overall.n == n
    report = validate(sub)
    assert report.ok, report.errors
    assert report.flags == [f"partial: seen covers {n} of 549 episodes"]
    assert verify(sub).ok
    res = CliRunner().invoke(app, ["leaderboard", "validate", str(out)])
    assert res.exit_code == 0 and f"ok   {out} (partial: seen covers {n} of 549 episodes)" in res.output
    res = CliRunner().invoke(app, ["leaderboard", "build", "--dir", str(site)])
    assert res.exit_code == 0, res.output
    md = (site / "README.md").read_text()
    assert f"| replay † (baseline) (partial: {n}/549) |" in md  # replay is privileged: a baseline
    rows = [line for line in md.splitlines() if line.startswith("| ") and "SR" not in line]
    assert rows[-1].startswith("| replay † (baseline) (partial")  # ranked after the complete rows
    assert '<span class="badge partial"' in (site / "index.html").read_text()


def test_partial_rows_are_checked_against_their_sequences() -> None:
    from lb_helpers import committed

    data = committed("votabench-replay")
    data["splits"]["seen"]["episodes"] = data["splits"]["seen"]["episodes"][:10]
    errors = validate(Submission.model_validate(data)).errors
    assert any("seen: 539 of 549 episodes have no sequence" in e for e in errors), errors  # not partial
    data["partial"] = True
    errors = validate(Submission.model_validate(data)).errors
    held = [e for e in errors if "but the episode sequences hold" in e]
    assert len(held) == 6 and held[0].startswith("seen Examine & Light: n = 72, but"), errors
    assert not any("have no sequence" in e for e in errors)


@pytest.mark.parametrize(
    ("option", "value", "words"),
    [
        ("name", "Bad Name", "name: 'Bad Name': use lower-case letters"),
        ("label", "L" * 100, "label: String should have at most 80 characters"),
        ("label", "two\nlines", "label: must be one line of printable text"),
    ],
)
def test_bad_options_are_one_line(replay_run: Path, option: str, value: str, words: str) -> None:
    from votabench.leaderboard.submit import build_submission

    kwargs = {"name": "ok-name", "baseline": True, option: value}
    with pytest.raises(SubmissionError) as e:
        build_submission([replay_run], **kwargs)  # type: ignore[arg-type]
    assert words in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_a_torn_last_line_reads_as_a_partial_run(replay_run: Path, tmp_path: Path) -> None:
    # the one reader's policy: a line cut by a kill is skipped (the run is then partial), never an error
    from votabench.leaderboard.submit import build_submission

    run = tmp_path / "run"
    shutil.copytree(replay_run, run)
    (run / "summary.json").unlink()  # killed before the summary was written
    data = (run / "episodes.jsonl").read_bytes()
    (run / "episodes.jsonl").write_bytes(data[: data.rstrip(b"\n").rfind(b"\n") + 1] + data[-200:-80])
    with pytest.raises(SubmissionError, match=r"a partial run \(1 selected not recorded; 548 of the 549"):
        build_submission([run], name="x")
    sub = build_submission([run], name="x", allow_partial=True, baseline=True)
    assert sub.partial and sub.splits["seen"].overall.n == 548


def test_a_non_utf8_record_is_one_line(replay_run: Path, tmp_path: Path) -> None:
    from votabench.leaderboard.submit import build_submission

    run = tmp_path / "run"
    shutil.copytree(replay_run, run)
    with (run / "episodes.jsonl").open("ab") as fh:
        fh.write(b'{"episode_id": "\xff"}\n')
    with pytest.raises(SubmissionError, match=r"episodes.jsonl:550: not UTF-8 text \(byte 0xff\)") as e:
        build_submission([run], name="x")
    assert "\n" not in str(e.value)
