"""Bounds of the OpenAI client against a real loopback server: answer size and a total deadline."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

pytest.importorskip("aiohttp", reason="the [openai] extra is not installed")

from typer.testing import CliRunner
from votabench_openai.policy import OpenAIPolicy

from votabench.backends.base import Observation
from votabench.cli.main import app
from votabench.data import load_episodes
from votabench.policies.base import AgentInput

FAST = {"backoff": 0.01, "max_retries": 0, "prompt_mode": "zero-shot", "model": "m"}
HUGE = "Reasoning: " + "blah " * 600_000 + "\nAction: find\nObject: apple"  # 3 MB


def _input() -> AgentInput:
    obs = Observation(instruction="goal", feedback="", object_words=("apple",), step_index=0)
    return AgentInput(lane=0, episode=load_episodes("seen")[0], observation=obs, history=[])


@pytest.mark.parametrize("chunked", [False, True], ids=["content-length", "chunked"])
def test_an_over_size_answer_is_an_error_not_a_record(chat_server, reply_cls, chunked) -> None:
    server = chat_server(lambda body, i: reply_cls(HUGE, chunked=chunked))
    policy = OpenAIPolicy(base_url=server.url, timeout=20.0, **{**FAST, "max_retries": 3})
    try:
        (out,) = policy.act([_input()])
    finally:
        policy.close()
    assert out.step == "" and out.raw is None
    assert "more than 1048576" in out.error or "longer than 1048576 bytes" in out.error
    assert len(server.requests) == 1  # not retried: the same request would get the same answer
    assert "retries" not in out.meta  # no follow-up quoting it either
    assert len(json.dumps(out.meta)) < 2000


def test_the_cap_is_an_option_and_answers_below_it_pass(chat_server, reply_cls) -> None:
    answer = "Reasoning: " + "x" * 5000 + "\nAction: find\nObject: apple"
    server = chat_server(lambda body, i: reply_cls(answer))
    small = OpenAIPolicy(base_url=server.url, max_response_bytes=4096, timeout=5.0, **FAST)
    big = OpenAIPolicy(base_url=server.url, max_response_bytes="65536", timeout=5.0, **FAST)
    try:
        (too_long,) = small.act([_input()])
        (fine,) = big.act([_input()])
    finally:
        small.close()
        big.close()
    assert "more than 4096" in too_long.error
    assert fine.step == "find apple" and fine.raw == answer


def test_a_follow_up_quotes_the_answer_but_the_record_keeps_one_copy(chat_server, reply_cls) -> None:
    long_answer = "I think " * 20_000  # 160 kB with no Action: two regen follow-ups quote it
    server = chat_server(lambda body, i: reply_cls(long_answer))
    policy = OpenAIPolicy(base_url=server.url, timeout=5.0, **FAST)
    try:
        (out,) = policy.act([_input()])
    finally:
        policy.close()
    assert [x["kind"] for x in out.meta["retries"]] == ["regen", "regen"]
    assert long_answer in server.requests[1]["messages"][1]["content"]  # sent, as the reference does
    recorded = json.dumps(out.meta)
    assert len(recorded) < 3 * len(long_answer) and all(len(x["prompt"]) < 2100 for x in out.meta["retries"])


def test_timeout_is_a_total_deadline_against_a_trickling_server(chat_server, reply_cls) -> None:
    # 0.2 s per byte for a ~200-byte answer: 40 s if each read had its own timeout, as before.
    server = chat_server(lambda body, i: reply_cls("Action: find\nObject: apple", trickle=0.2))
    policy = OpenAIPolicy(base_url=server.url, timeout=1.0, **FAST)
    try:
        t0 = time.perf_counter()
        (out,) = policy.act([_input()])
        elapsed = time.perf_counter() - t0
    finally:
        policy.close()
    assert out.step == "" and "timeout after 1s" in out.error
    assert elapsed < 6.0, elapsed

    retried = OpenAIPolicy(base_url=server.url, timeout=1.0, **{**FAST, "max_retries": 1})
    try:
        t0 = time.perf_counter()
        (out,) = retried.act([_input()])
        elapsed = time.perf_counter() - t0
    finally:
        retried.close()
    assert "gave up after 2 attempts" in out.error and elapsed < 8.0, elapsed


def test_eval_with_a_huge_answer_writes_a_small_record(chat_server, reply_cls, tmp_path: Path) -> None:
    server = chat_server(lambda body, i: reply_cls(HUGE))
    args = ["eval", "--policy", "openai", "--split", "seen", "--limit", "2", "--model", "m",
            "--base-url", server.url, "--prompt-mode", "zero-shot", "--out", str(tmp_path / "run"),
            "--no-progress", "--policy-arg", "max_retries=2", "--policy-arg", "backoff=0.01"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    size = (tmp_path / "run" / "episodes.jsonl").stat().st_size
    assert size < 20_000, size
    recs = [json.loads(x) for x in (tmp_path / "run" / "episodes.jsonl").read_text().splitlines()]
    assert all("max_response_bytes" in r["steps"][0]["policy_error"] for r in recs)
