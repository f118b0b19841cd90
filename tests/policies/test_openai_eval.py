"""``votabench eval --policy openai`` end to end against a loopback chat-completions server."""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("aiohttp", reason="the [openai] extra is not installed")

from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.data import load_episodes

DONE = "Reasoning: finished.\nAction: done\nObject: none"


def _prompt_text(body: dict[str, Any]) -> str:
    content = body["messages"][-1]["content"]
    return content if isinstance(content, str) else " ".join(p.get("text", "") for p in content)


def _goal(text: str) -> str | None:
    m = re.search(r"Main Goal: (.*)", text)
    return m.group(1).strip() if m else None


def _objects(text: str) -> list[str]:
    m = re.search(r"Object List: (\[.*?\])", text) or re.search(r"object one of (\[.*?\])", text)
    return ast.literal_eval(m.group(1)) if m else []


def _eval(*args: str) -> None:
    result = CliRunner().invoke(app, ["eval", "--policy", "openai", "--split", "seen", *args])
    assert result.exit_code == 0, result.output


def test_eval_keeps_concurrency_requests_in_flight(
    chat_server, reply_cls, tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", "sk-never-recorded-42")
    server = chat_server(lambda body, i: reply_cls(DONE, delay=0.1))
    _eval("--model", "M", "--base-url", server.url, "--limit", "20", "--concurrency", "8",
          "--prompt-mode", "zero-shot", "--out", str(tmp_path / "run"))  # fmt: skip
    assert server.max_in_flight == 8
    assert len(server.requests) == 20 and {b["model"] for b in server.requests} == {"M"}
    records = [json.loads(x) for x in (tmp_path / "run" / "episodes.jsonl").read_text().splitlines()]
    assert len(records) == 20 and all(r["end_reason"] == "done" for r in records)
    assert all(r["steps"][0]["raw"] == DONE for r in records)
    assert server.headers[0]["Authorization"] == "Bearer sk-never-recorded-42"
    for f in (tmp_path / "run").iterdir():  # the key reached the server and no file of the run
        assert "sk-never-recorded" not in f.read_text()


def test_eval_records_every_kind_of_server_outcome(chat_server, reply_cls, tmp_path: Path) -> None:
    R = reply_cls
    episodes, goals = [], set()
    for e in load_episodes("seen"):
        if e.instruction.strip() not in goals:
            goals.add(e.instruction.strip())
            episodes.append(e)
    names = ["good", "bracketed", "wrongcase", "Done", "empty", "unknown", "429", "500", "slow", "drop"]
    episodes = episodes[: len(names)]
    scenario = dict(zip((e.instruction.strip() for e in episodes), names, strict=True))
    calls: dict[str, int] = {}

    def responder(body: dict[str, Any], index: int) -> Any:
        text = _prompt_text(body)
        goal = _goal(text)
        if goal is None:  # a remap/regen follow-up
            return R(f"Action: find\nObject: {_objects(text)[0]}") if "spaceship" in text else R("")
        obj = _objects(text)[0]
        name = scenario[goal]
        k = calls[goal] = calls.get(goal, 0) + 1
        good = R(f"Reasoning: look for it.\nAction: find\nObject: {obj}")
        script = {
            "good": [good],
            "bracketed": [R(f"Action: [find]\nObject: [{obj}]")],
            "wrongcase": [R(f"Action: FIND\nObject: {obj.upper() if obj != 'CD' else obj}")],
            "Done": [R(f"Action: Done\nObject: {obj}")],
            "empty": [R("")],
            "unknown": [R("Action: find\nObject: spaceship")],
            "429": [R(status=429, retry_after=0), good],
            "500": [R(status=500), R(status=500)],
            "slow": [R(DONE, delay=0.8), R(DONE, delay=0.8)],
            "drop": [R(drop=True), good],
        }[name]
        return script[k - 1] if k <= len(script) else R(DONE)

    server = chat_server(responder)
    ids = ",".join(e.id for e in episodes)
    args = ["--model", "M", "--base-url", server.url, "--episodes", ids, "--concurrency", "4",
            "--prompt-mode", "zero-shot", "--policy-arg", "timeout=0.3", "--policy-arg", "max_retries=1",
            "--policy-arg", "backoff=0.01", "--out", str(tmp_path / "run")]  # fmt: skip
    result = CliRunner().invoke(app, ["eval", "--policy", "openai", "--split", "seen", *args])
    # Two episodes met server failures (500s, timeouts) after retries: the run is incomplete (exit 3).
    assert result.exit_code == 3 and "2 episodes failed on infrastructure errors" in result.output
    records = {
        json.loads(x)["episode_id"]: json.loads(x) for x in (tmp_path / "run" / "episodes.jsonl").open()
    }
    assert len(records) == len(episodes)  # the run completed: every episode has its record
    rec = {name: records[e.id] for e, name in zip(episodes, names, strict=True)}

    def first(name: str) -> dict[str, Any]:
        return rec[name]["steps"][0]

    for name in ("good", "bracketed", "wrongcase", "429", "drop", "unknown"):
        s = first(name)
        assert s["kind"] == "executed" and s["step"].startswith("find ") and s["policy_error"] is None, (
            name,
            s,
        )
        assert rec[name]["end_reason"] == "done" and rec[name]["n_outputs"] == 2
    assert first("bracketed")["raw"].startswith("Action: [find]")
    assert [a.get("status") for a in first("429")["policy_meta"]["http_attempts"]] == [429, 200]
    assert "connection error" in first("drop")["policy_meta"]["http_attempts"][0]["error"]
    assert first("unknown")["policy_meta"]["retries"][0]["kind"] == "remap"
    assert (
        rec["Done"]["n_outputs"] == 1
        and first("Done")["kind"] == "done"
        and first("Done")["step"].startswith("done ")
    )
    # An unusable answer: an invalid first output, with its reason.
    assert "no Action and Object" in first("empty")["policy_error"]
    assert [x["kind"] for x in first("empty")["policy_meta"]["retries"]] == ["regen", "regen"]
    assert first("empty")["kind"] == "invalid" and rec["empty"]["end_reason"] == "first_step_invalid"
    # Failed requests are the infrastructure's failures, not the model's: retryable errors, no step.
    assert "HTTP 500" in rec["500"]["error"] and "gave up after 2 attempts" in rec["500"]["error"]
    assert "timeout after 0.3s" in rec["slow"]["error"]
    for name in ("500", "slow"):
        assert rec[name]["error_kind"] == "infra" and rec[name]["end_reason"] == "error"
        assert rec[name]["steps"] == [] and not rec[name]["success"]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary  # the run's summary was written despite the failures
