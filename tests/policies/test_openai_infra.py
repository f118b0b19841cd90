"""A dead server is not a bad model: failed requests are retryable infra errors, the run stops early,
``--resume`` redoes them, and option values that would fail every request are refused before any."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("aiohttp", reason="the [openai] extra is not installed")

from typer.testing import CliRunner

from votabench.cli.main import app

DONE = "Reasoning: finished.\nAction: done\nObject: none"


def _eval(server_url: str, out: Path, *args: str):
    return CliRunner().invoke(app, [
        "eval", "--policy", "openai", "--split", "seen", "--model", "M", "--base-url", server_url,
        "--prompt-mode", "zero-shot", "--policy-arg", "max_retries=1", "--policy-arg", "backoff=0.01",
        "--no-progress", "--out", str(out), *args])  # fmt: skip


def _records(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines() if x.strip()]


def test_a_server_failing_every_request_stops_the_run_and_resume_redoes_those_episodes(
    chat_server, reply_cls, tmp_path: Path
) -> None:
    state = {"up": False}
    server = chat_server(lambda body, i: reply_cls(DONE) if state["up"] else reply_cls(status=500))
    out = tmp_path / "run"
    r = _eval(server.url, out, "--limit", "60", "--lanes", "4", "--max-infra-errors", "8")
    assert r.exit_code == 3, r.output
    assert "stopped early" in r.output and "the last 8 episodes all failed on infrastructure" in r.output
    recs = _records(out)
    assert 8 <= len(recs) < 60 and all(x["error_kind"] == "infra" and "HTTP 500" in x["error"] for x in recs)
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["complete"] and summary["n_infra_errors"] == len(recs) and summary["stop_reason"]
    n_failed = len(recs)

    state["up"] = True  # the server is fixed: the resume runs the failed episodes again, and the rest
    r = _eval(server.url, out, "--limit", "60", "--lanes", "4", "--resume")
    assert r.exit_code == 0, r.output
    assert f"retried: {n_failed} episodes" in r.output
    recs = _records(out)
    assert len(recs) == len({x["episode_id"] for x in recs}) == 60
    assert all(x["error"] is None and x["end_reason"] == "done" for x in recs)
    assert len((out / "retried.jsonl").read_text().splitlines()) == n_failed  # kept for the record
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["n_infra_errors"] == 0


def test_a_model_that_answers_badly_is_not_an_infra_error(chat_server, reply_cls, tmp_path: Path) -> None:
    server = chat_server(lambda body, i: reply_cls("no idea"))  # 200s with unusable text: the model's fault
    r = _eval(server.url, tmp_path / "run", "--limit", "30", "--max-infra-errors", "2",
              "--policy-arg", "parse_retries=0")  # fmt: skip
    assert r.exit_code == 0, r.output
    recs = _records(tmp_path / "run")
    assert len(recs) == 30 and all(x["end_reason"] == "first_step_invalid" and not x["error"] for x in recs)


@pytest.mark.parametrize(
    "args", [["--temperature", "nan"], ["--policy-arg", "temperature=Infinity"]], ids=["nan", "inf"]
)
def test_non_finite_option_values_are_refused_before_any_request(
    chat_server, reply_cls, tmp_path: Path, args: list[str]
) -> None:
    server = chat_server(lambda body, i: reply_cls(DONE))
    r = _eval(server.url, tmp_path / "run", "--limit", "3", *args)
    assert r.exit_code != 0
    assert isinstance(r.exception, Exception) and "temperature" in str(r.exception)
    assert "not a finite number" in str(r.exception)
    assert server.requests == [] and not (tmp_path / "run" / "episodes.jsonl").exists()
