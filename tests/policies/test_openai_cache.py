"""The cache of model calls and the token accounting of ``--policy openai`` (issue 22, items 2 and 3),
end to end against a real chat-completions server on loopback."""

from __future__ import annotations

import ast
import hashlib
import json
import re
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("aiohttp", reason="the [openai] extra is not installed")

from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.policies.cache import FILE_NAME

# Marks of where an answer came from and what it took, which may differ between two runs of one eval.
VOLATILE = {"latency_s", "http_attempts", "cached", "policy_s", "timings", "generate_s"}


def _text(body: dict[str, Any]) -> str:
    content = body["messages"][-1]["content"]
    return content if isinstance(content, str) else " ".join(p.get("text", "") for p in content)


def _answer(body: dict[str, Any]) -> str:
    """A deterministic model: the same request always gets the same answer, a few steps, then done."""
    text = _text(body)
    m = re.search(r"Object List: (\[.*?\])", text) or re.search(r"object one of (\[.*?\])", text)
    objects = ast.literal_eval(m.group(1)) if m else []
    if not objects or int(hashlib.sha256(text.encode()).hexdigest(), 16) % 3 == 0:
        return "Reasoning: finished.\nAction: done\nObject: none"
    return f"Reasoning: look first.\nAction: find\nObject: {objects[0]}"


_FIND = "Reasoning: look first.\nAction: find\nObject: apple"


def _eval(out: Path, url: str, *args: str, env: dict[str, str] | None = None) -> Any:
    return CliRunner().invoke(app, [
        "eval", "--policy", "openai", "--split", "seen", "--limit", "4", "--prompt-mode", "zero-shot",
        "--model", "M", "--base-url", url, "--policy-arg", "max_retries=0", "--policy-arg", "backoff=0.01",
        "--lanes", "2", "--no-progress", "--out", str(out), *args], env=env)  # fmt: skip


def _records(run: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (run / "episodes.jsonl").read_text().splitlines() if x.strip()]


def _stable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _stable(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [_stable(v) for v in value]
    return value


def _calls(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [c for r in records for s in r["steps"] for c in s["policy_meta"].get("calls", [])]


def test_a_greedy_rerun_with_the_cache_sends_no_request(chat_server, reply_cls, tmp_path, monkeypatch):
    # built at run time, so no key-shaped string sits in the repository
    monkeypatch.setenv("OPENAI_API_KEY", "sk-" + "cache-never-stores-this-key-77")
    server = chat_server(lambda body, i: reply_cls(_answer(body)))
    cache = tmp_path / "cache"
    first = _eval(tmp_path / "a", server.url, "--cache", str(cache))
    assert first.exit_code == 0, first.output
    n_first = len(server.requests)
    assert n_first > 4  # several steps per episode
    second = _eval(tmp_path / "b", server.url, "--cache", str(cache))
    assert second.exit_code == 0, second.output
    assert len(server.requests) == n_first  # the re-run asked the server nothing

    a, b = _records(tmp_path / "a"), _records(tmp_path / "b")
    assert _stable(a) == _stable(b)  # identical apart from timings and the cache marks
    assert {c["cached"] for c in _calls(a)} == {False} and {c["cached"] for c in _calls(b)} == {True}
    assert all(s["policy_meta"]["cached"] for r in b for s in r["steps"])

    summary_a = json.loads((tmp_path / "a" / "summary.json").read_text())
    summary_b = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary_a["cache"] == {"hits": 0, "misses": n_first, "cached_outputs": 0}
    n_outputs = sum(len(r["steps"]) for r in b)
    assert summary_b["cache"] == {"hits": n_first, "misses": 0, "cached_outputs": n_outputs}
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert manifest["cache"]["dir"] == str(cache) and manifest["cache"]["hits"] == n_first
    assert "cache: " + f"{n_first} hits, 0 misses" in second.output
    # The answers as they were (tokens included), never the key the requests carried.
    assert summary_b["usage"]["total_tokens"] == summary_a["usage"]["total_tokens"]
    for f in cache.iterdir():
        assert b"sk-cache-never-stores" not in f.read_bytes()


def test_an_interrupted_run_resumed_with_the_cache_pays_for_no_answer_twice(chat_server, reply_cls, tmp_path):
    state: dict[str, Any] = {"answered": 0, "limit": 5}
    answered: list[str] = []

    def respond(body: dict[str, Any], i: int) -> Any:
        if state["limit"] is None:
            return reply_cls(_answer(body))
        if state["answered"] >= state["limit"]:
            return reply_cls(status=503)  # the server died, mid-episode
        state["answered"] += 1
        answered.append(json.dumps(body["messages"], sort_keys=True))
        return reply_cls(_FIND)  # no episode ends before it dies

    server = chat_server(respond)
    cache, out = tmp_path / "cache", tmp_path / "run"
    first = _eval(out, server.url, "--cache", str(cache))
    assert first.exit_code == 3, first.output  # episodes cut short by the dead server: infra errors
    assert json.loads((out / "summary.json").read_text())["n_infra_errors"] > 0
    paid = set(answered)
    assert len(paid) == 5

    state["limit"] = None  # the server is back
    n_before = len(server.requests)
    again = _eval(out, server.url, "--cache", str(cache), "--resume")
    assert again.exit_code == 0, again.output
    resent = [json.dumps(b["messages"], sort_keys=True) for b in server.requests[n_before:]]
    assert resent and not paid & set(resent)  # none of the answers it had was asked for again
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["cache"]["hits"] == 5  # each answer it had, from the cache


def test_summary_holds_the_token_totals_the_server_reported(chat_server, reply_cls, tmp_path):
    server = chat_server(lambda body, i: reply_cls(_answer(body)))  # usage: 10 prompt, 5 completion
    r = _eval(tmp_path / "run", server.url)
    assert r.exit_code == 0, r.output
    n = len(server.requests)
    usage = json.loads((tmp_path / "run" / "summary.json").read_text())["usage"]
    assert usage["n_calls"] == n and usage["n_calls_without_usage"] == 0
    assert (usage["prompt_tokens"], usage["completion_tokens"], usage["total_tokens"]) == (
        10 * n,
        5 * n,
        15 * n,
    )
    records = _records(tmp_path / "run")
    n_steps = sum(len(x["steps"]) for x in records)
    assert usage["per_episode"]["total_tokens"] == round(15 * n / len(records), 2)
    assert usage["per_step"]["total_tokens"] == round(15 * n / n_steps, 2)
    assert usage["latency_s"]["n"] == n and 0 < usage["latency_s"]["p50"] <= usage["latency_s"]["p95"]
    assert "cache" not in json.loads((tmp_path / "run" / "summary.json").read_text())  # no cache asked
    assert f"{n} model calls, {15 * n:,} tokens" in r.output


def test_the_cache_directory_may_come_from_the_environment(chat_server, reply_cls, tmp_path):
    server = chat_server(lambda body, i: reply_cls(_answer(body)))
    env = {"VOTABENCH_CACHE": str(tmp_path / "env-cache")}
    assert _eval(tmp_path / "a", server.url, env=env).exit_code == 0
    n = len(server.requests)
    assert (tmp_path / "env-cache" / FILE_NAME).is_file()
    assert _eval(tmp_path / "b", server.url, env=env).exit_code == 0
    assert len(server.requests) == n


def test_report_and_compare_show_what_the_runs_cost(chat_server, reply_cls, tmp_path):
    server = chat_server(lambda body, i: reply_cls(_answer(body)))
    assert _eval(tmp_path / "a", server.url).exit_code == 0
    n = len(server.requests)
    assert _eval(tmp_path / "b", server.url, "--cache", str(tmp_path / "cache")).exit_code == 0
    r = CliRunner().invoke(app, ["report", str(tmp_path / "a"), "--trajectories", "0", "--no-plots"])
    assert r.exit_code == 0, r.output
    md = (tmp_path / "a" / "report" / "report.md").read_text()
    assert "## Cost" in md and f"| tokens | {15 * n:,} |" in md and "p50 " in md
    analysis = json.loads((tmp_path / "a" / "report" / "analysis.json").read_text())
    assert analysis["summary"]["usage"]["prompt_tokens"] == 10 * n
    r = CliRunner().invoke(app, ["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--resamples", "50"])
    assert r.exit_code == 0, r.output
    assert "**Cost** (the shared episodes)" in r.output
    rows = [line for line in r.output.splitlines() if line.startswith(("| a |", "| b |"))]
    assert len(rows) == 2 and all(f"| {n:,} | {15 * n:,} |" in row for row in rows), rows
    r = CliRunner().invoke(
        app, ["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--json", "--resamples", "50"]
    )
    usage = {u["group"]: u["usage"] for u in json.loads(r.output)["usage"]}
    assert usage["a"]["total_tokens"] == usage["b"]["total_tokens"] == 15 * n


def test_a_submission_says_how_many_answers_came_from_the_cache(chat_server, reply_cls, tmp_path):
    from votabench.leaderboard.submit import build_submission

    server = chat_server(lambda body, i: reply_cls(_answer(body)))
    cache = tmp_path / "cache"
    assert _eval(tmp_path / "a", server.url, "--cache", str(cache)).exit_code == 0
    n = len(server.requests)
    assert _eval(tmp_path / "b", server.url, "--cache", str(cache)).exit_code == 0
    fresh = build_submission([tmp_path / "a"], name="fresh", allow_partial=True)
    cached = build_submission([tmp_path / "b"], name="cached", allow_partial=True)
    assert fresh.provenance is not None and fresh.provenance.cache_hits == 0
    assert cached.provenance is not None and cached.provenance.cache_hits == n


def test_worker_processes_share_the_cache(chat_server, reply_cls, tmp_path):
    server = chat_server(lambda body, i: reply_cls(_answer(body)))
    cache = tmp_path / "cache"
    assert _eval(tmp_path / "a", server.url, "--cache", str(cache), "--workers", "2").exit_code == 0
    n = len(server.requests)
    r = _eval(tmp_path / "b", server.url, "--workers", "2", env={"VOTABENCH_CACHE": str(cache)})
    assert r.exit_code == 0, r.output
    assert len(server.requests) == n  # both workers answered from the one cache
    assert json.loads((tmp_path / "b" / "manifest.json").read_text())["config"]["cache"] == str(cache)


def test_sampled_calls_are_stored_per_draw(chat_server, reply_cls, tmp_path):
    from votabench_openai.policy import OpenAIPolicy

    from votabench.backends.base import Observation
    from votabench.data import load_episodes
    from votabench.policies.base import AgentInput
    from votabench.policies.cache import using

    objects = ["apple", "fridge", "microwave", "counter top"]
    server = chat_server(lambda body, i: reply_cls(f"Action: find\nObject: {objects[i % 4]}"))
    ep = load_episodes("seen")[0]
    obs = Observation(ep.instruction, "", tuple(objects), 0)
    inp = AgentInput(lane=0, episode=ep, observation=obs, history=[])

    def draws() -> list[str]:
        with using(tmp_path / "cache"):
            policy = OpenAIPolicy(model="M", base_url=server.url, prompt_mode="zero-shot", max_retries=0)
        try:
            return [o.step for _ in range(2) for o in policy.sample(inp, 2, 0.8)]
        finally:
            policy.close()

    first = draws()
    # One request per sample call (n=2: two choices); the second identical request is a new draw.
    assert len(server.requests) == 2 and first == ["find apple"] * 2 + ["find fridge"] * 2
    assert draws() == first and len(server.requests) == 2  # a re-run meets the same draws, in order
