"""The OpenAI-compatible policy against a real chat-completions server on loopback.

Each lane of one ``act`` call gets its own scripted behaviour (chosen by the goal text in its prompt),
so a single batch mixes good answers, bad answers and server failures, as a real run does.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import re
from typing import Any

import pytest

pytest.importorskip("aiohttp", reason="the [openai] extra is not installed")

from PIL import Image
from votabench_openai.judge import OpenAIJudge
from votabench_openai.policy import FOLLOW_UP_SYSTEM, OpenAIPolicy

from votabench.backends.base import Observation
from votabench.data import load_episodes
from votabench.policies.base import AgentInput, HistoryItem, JudgeRequest

OBJECTS = ("CD", "apple", "counter top", "fridge", "microwave")
FAST = {"backoff": 0.01, "timeout": 2.0, "max_retries": 2, "prompt_mode": "zero-shot"}


def _input(
    scenario: str, lane: int = 0, image: Any = None, history: list[HistoryItem] | None = None
) -> AgentInput:
    ep = load_episodes("seen")[0]
    obs = Observation(
        instruction=f"scenario {scenario}", feedback="", object_words=OBJECTS, step_index=0, image=image
    )
    return AgentInput(lane=lane, episode=ep, observation=obs, history=history or [])


def _scenario(body: dict[str, Any]) -> str | None:
    """The scenario named in a planner prompt; None for follow-ups (remap/regen) and judge prompts."""
    for m in body["messages"]:
        content = m["content"]
        text = content if isinstance(content, str) else " ".join(p.get("text", "") for p in content)
        hit = re.search(r"Main Goal: scenario (\S+)", text)
        if hit:
            return hit.group(1)
    return None


def _is_follow_up(body: dict[str, Any]) -> bool:
    return body["messages"][0] == {"role": "system", "content": FOLLOW_UP_SYSTEM}


def test_one_batch_mixing_every_kind_of_answer_and_failure(chat_server, reply_cls) -> None:
    R = reply_cls
    seen: dict[str, int] = {}
    answers = {
        "good": [R("Reasoning: the apple is needed first.\nAction: find\nObject: apple")],
        "bracketed": [R("Reasoning: open it.\nAction: [open]\nObject: [fridge]")],
        "wrongcase": [R("Action: Pick Up\nObject: Apple")],
        "cd": [R("Action: find\nObject: CD")],
        "done": [R("Reasoning: finished.\nAction: done\nObject: none")],
        "Done": [R("Action: Done\nObject: apple")],
        "empty": [R("")],
        "null": [R(None)],
        "unknown": [R("Action: pick up\nObject: spaceship")],
        "429": [R(status=429, retry_after=0), R("Action: find\nObject: fridge")],
        "500": [R(status=500), R(status=500), R(status=500)],
        "slow": [R("Action: find\nObject: apple", delay=0.6)] * 3,
        "drop": [R(drop=True), R("Action: find\nObject: microwave")],
        "malformed": [R(malformed=True)] * 3,
        "400": [R(status=400)],
    }

    def responder(body: dict[str, Any], index: int) -> Any:
        if _is_follow_up(body):
            prompt = body["messages"][1]["content"]
            # Remap of the unknown object: choose a listed one; regens of empty answers stay empty.
            if "spaceship" in prompt:
                return R("Action: pick up\nObject: apple")
            return R("")
        name = _scenario(body)
        assert name is not None
        k = seen.get(name, 0)
        seen[name] = k + 1
        script = answers[name]
        return script[min(k, len(script) - 1)]

    server = chat_server(responder)
    policy = OpenAIPolicy(model="m", base_url=server.url, concurrency=16, **{**FAST, "timeout": 0.3})
    names = list(answers)
    try:
        outs = policy.act([_input(n, lane=i) for i, n in enumerate(names)])
    finally:
        policy.close()
    got = dict(zip(names, outs, strict=True))

    assert got["good"].step == "find apple" and got["good"].error is None
    assert got["good"].meta["reasoning"] == "the apple is needed first."
    assert got["good"].raw.startswith("Reasoning:")
    assert got["bracketed"].step == "open fridge"
    assert got["wrongcase"].step == "pick up apple"
    assert got["cd"].step == "find CD"
    assert got["done"].step == "done"
    assert (
        got["Done"].step == "done apple"
    )  # "Done" is not caught by the parser; the session's substring rule is

    # Empty and null contents: two regen follow-ups (the reference's flow), both recorded, then invalid.
    for name in ("empty", "null"):
        out = got[name]
        assert out.step == "" and "no Action and Object" in out.error
        assert [x["kind"] for x in out.meta["retries"]] == ["regen", "regen"]
    # Unknown object: one remap follow-up that lists the valid objects, then a valid step.
    unk = got["unknown"]
    assert unk.step == "pick up apple" and unk.error is None
    assert unk.raw == "Action: pick up\nObject: spaceship"
    (ex,) = unk.meta["retries"]
    assert ex["kind"] == "remap" and "'counter top'" in ex["prompt"] and ex["step"] == "pick up apple"

    assert got["429"].step == "find fridge"
    assert [a.get("status") for a in got["429"].meta["http_attempts"]] == [429, 200], got["429"].meta
    assert (
        got["500"].step == ""
        and "HTTP 500" in got["500"].error
        and "gave up after 3 attempts" in got["500"].error
    )
    assert len(got["500"].meta["http_attempts"]) == 3
    assert got["slow"].step == "" and "timeout after 0.3s" in got["slow"].error
    assert got["drop"].step == "find microwave"
    assert "connection error" in got["drop"].meta["http_attempts"][0]["error"]
    assert got["malformed"].step == "" and "malformed response body" in got["malformed"].error
    # A 400 is the request's fault: no retries.
    assert "HTTP 400" in got["400"].error and len(got["400"].meta["http_attempts"]) == 1
    # Every output is JSON-serialisable as the episode record needs it.
    json.dumps([dataclasses.asdict(o) for o in outs])


def test_follow_up_requests_carry_their_own_token_cap(chat_server, reply_cls) -> None:
    """follow_up_tokens (issue 23.3) is the max_tokens of remap/regen requests only; unset, a follow-up
    asks for as many tokens as a first request (the reference protocol). Each exchange records it."""
    server = chat_server(lambda body, i: reply_cls("Action: grab\nObject: apple"))
    for extra, cap in (({}, 64), ({"follow_up_tokens": "16"}, 16)):
        policy = OpenAIPolicy(model="m", base_url=server.url, max_tokens=64, **FAST, **extra)
        server.requests.clear()
        try:
            (out,) = policy.act([_input("x")])
        finally:
            policy.close()
        assert [b["max_tokens"] for b in server.requests] == [64, cap, cap]
        assert [x["max_tokens"] for x in out.meta["retries"]] == [cap, cap]


def test_no_follow_ups_when_parse_retries_is_zero(chat_server, reply_cls) -> None:
    server = chat_server(lambda body, i: reply_cls("Action: grab\nObject: apple"))
    policy = OpenAIPolicy(model="m", base_url=server.url, parse_retries=0, **FAST)
    try:
        (out,) = policy.act([_input("x")])
    finally:
        policy.close()
    assert out.step == "" and "action 'grab' is not in the Action List" in out.error
    assert "retries" not in out.meta and len(server.requests) == 1


def test_request_carries_image_prompt_and_options(chat_server, reply_cls, monkeypatch) -> None:
    monkeypatch.setenv("MY_SERVER_KEY", "sk-test-secret-123")
    server = chat_server(lambda body, i: reply_cls("Action: find\nObject: apple"))
    img = Image.new("RGB", (64, 48), (200, 30, 30))
    hist = [
        HistoryItem("find apple", "success "),
        HistoryItem("pick up fridge", "failed because Cannot find Fridge"),
    ]
    policy = OpenAIPolicy(
        model="m",
        base_url=server.url,
        api_key_env="MY_SERVER_KEY",
        temperature=0.25,
        max_tokens=77,
        seed=5,
        extra_body={"top_k": 20, "repetition_penalty": 1.05},
        **{**FAST, "prompt_mode": "icl"},  # the default mode: five example plans from the expert
    )
    try:
        (out,) = policy.act([_input("img", image=img, history=hist)])
    finally:
        policy.close()
    (body,) = server.requests
    assert (
        body["model"] == "m"
        and body["temperature"] == 0.25
        and body["max_tokens"] == 77
        and body["seed"] == 5
    )
    (msg,) = body["messages"]  # one user message, no system message (as the reference for open models)
    image_part, text_part = msg["content"]
    url = image_part["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    assert Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).size == (64, 48)
    text = text_part["text"]
    assert "#Step 1: find apple (this action success )" in text
    assert "#Step 2: pick up fridge (this action failed because Cannot find Fridge)" in text
    assert "Object List: ['CD', 'apple', 'counter top', 'fridge', 'microwave']" in text
    assert text.index("Example 5\nGoal: ") < text.index("Main Goal: scenario img")
    assert out.meta["prompt_mode"] == "icl"
    # The key reaches the server, and nothing else.
    assert server.headers[0]["Authorization"] == "Bearer sk-test-secret-123"
    assert "sk-test-secret" not in json.dumps(dataclasses.asdict(out)) + repr(policy) + repr(policy.client)


def test_each_image_is_encoded_once_off_the_event_loop_and_losslessly(chat_server, reply_cls) -> None:
    """Issue 23.2: one image object is encoded once however often it is sent (a lane retried alone, the
    collector's samples of one node), on the calling thread, not the client's loop; PNG stays lossless."""
    server = chat_server(lambda body, i: reply_cls("Action: find\nObject: apple"))
    img = Image.new("RGB", (96, 64), (10, 120, 200))
    img.paste((250, 250, 0), (10, 10, 40, 30))
    other = img.copy()  # equal pixels, another object: encoded on its own
    policy = OpenAIPolicy(model="m", base_url=server.url, **FAST)
    try:
        policy.act([_input("a", image=img), _input("b", lane=1, image=img)])
        policy.act([_input("a", image=img)])
        policy.sample(_input("a", image=img), 3, 0.7)
        policy.act([_input("c", image=other)])
    finally:
        policy.close()
    assert policy.images.encoded == 2
    assert policy.images.threads and "votabench-openai" not in policy.images.threads
    urls = [b["messages"][-1]["content"][0]["image_url"]["url"] for b in server.requests]
    assert len(urls) >= 5 and len(set(urls)) == 1  # other's encoding is byte-identical too
    sent = Image.open(io.BytesIO(base64.b64decode(urls[0].split(",", 1)[1])))
    assert sent.format == "PNG" and sent.convert("RGB").tobytes() == img.tobytes()


def test_max_in_flight_is_the_concurrency(chat_server, reply_cls) -> None:
    server = chat_server(lambda body, i: reply_cls("Action: find\nObject: apple", delay=0.15))
    policy = OpenAIPolicy(model="m", base_url=server.url, concurrency=4, **FAST)
    try:
        outs = policy.act([_input("c", lane=i) for i in range(12)])
    finally:
        policy.close()
    assert all(o.step == "find apple" for o in outs)
    assert server.max_in_flight == 4 and policy.client.max_in_flight == 4


def test_model_is_taken_from_the_server_when_not_given(chat_server, reply_cls) -> None:
    server = chat_server(lambda body, i: reply_cls("Action: find\nObject: apple"))
    policy = OpenAIPolicy(base_url=server.url, **FAST)
    try:
        policy.act([_input("a", lane=0), _input("b", lane=1)])
    finally:
        policy.close()
    assert [b["model"] for b in server.requests] == ["served-model", "served-model"]


def test_sample_uses_n_and_falls_back_to_separate_requests(chat_server, reply_cls) -> None:
    server = chat_server(lambda body, i: reply_cls("Action: find\nObject: fridge"))
    policy = OpenAIPolicy(model="m", base_url=server.url, **FAST)
    try:
        outs = policy.sample(_input("s"), k=3, temperature=0.8)
    finally:
        policy.close()
    assert [o.step for o in outs] == ["find fridge"] * 3
    assert (
        len(server.requests) == 1
        and server.requests[0]["n"] == 3
        and server.requests[0]["temperature"] == 0.8
    )

    one_choice = chat_server(lambda body, i: reply_cls("Action: open\nObject: fridge", n=1))  # ignores n
    policy = OpenAIPolicy(model="m", base_url=one_choice.url, seed=7, **FAST)
    try:
        outs = policy.sample(_input("s"), k=3, temperature=0.8)
    finally:
        policy.close()
    assert [o.step for o in outs] == ["open fridge"] * 3 and len(one_choice.requests) == 3
    assert sorted(b["seed"] for b in one_choice.requests) == [7, 8, 9]  # distinct seeds: distinct samples


def test_bad_options_are_clear_errors() -> None:
    from votabench.errors import VotabenchError

    with pytest.raises(VotabenchError, match="base_url must start with http"):
        OpenAIPolicy(model="m", base_url="localhost:8000")
    with pytest.raises(VotabenchError, match="concurrency must be at least 1"):
        OpenAIPolicy(model="m", base_url="http://127.0.0.1:1/v1", concurrency=0)
    with pytest.raises(VotabenchError, match="unknown prompt mode"):
        OpenAIPolicy(model="m", base_url="http://127.0.0.1:1/v1", prompt_mode="two-shot")
    for bad, message in [
        ({"timeout": "abc"}, "timeout must be a number, got 'abc'"),
        ({"timeout": float("nan")}, "timeout must be a positive number of seconds, got nan"),
        ({"max_response_bytes": 0}, "max_response_bytes must be at least 1, got 0"),
        ({"max_retries": "many"}, "max_retries must be an integer, got 'many'"),
        ({"image_format": "gif"}, "image_format must be PNG or JPEG, got 'gif'"),
        ({"extra_body": "top_k=20"}, "extra_body must be a JSON object, got 'top_k=20'"),
        ({"send_image": "maybe"}, "send_image must be true or false, got 'maybe'"),
        ({"seed": "s"}, "seed must be an integer, got 's'"),
    ]:
        with pytest.raises(VotabenchError) as e:
            OpenAIPolicy(model="m", base_url="http://127.0.0.1:1/v1", preflight=False, **bad)
        assert str(e.value) == message


def test_unreachable_server_is_one_clear_error_at_start() -> None:
    from votabench.errors import VotabenchError

    with pytest.raises(
        VotabenchError, match=r"cannot reach http://127\.0\.0\.1:9/v1 .*is the server running"
    ):
        OpenAIPolicy(model="m", base_url="http://127.0.0.1:9/v1", **FAST)


def test_server_lost_during_a_run_is_a_recorded_failure() -> None:
    opts = {**FAST, "max_retries": 1, "preflight": False}
    policy = OpenAIPolicy(model="m", base_url="http://127.0.0.1:9/v1", **opts)
    try:
        (out,) = policy.act([_input("x")])
    finally:
        policy.close()
    assert out.step == "" and "connection error" in out.error and "gave up after 2 attempts" in out.error


def test_judge_scores_with_goal_progress_prompt(chat_server, reply_cls) -> None:
    answers = iter(["Analysis: good order.\nGoal Progress Score: [4]", "no digits at all", "Score 2 or 3"])
    server = chat_server(lambda body, i: reply_cls(next(answers)))
    judge = OpenAIJudge(model="j", base_url=server.url, concurrency=1, backoff=0.01, timeout=2.0)
    ep = load_episodes("seen")[0]
    reqs = [
        JudgeRequest(
            ep, [HistoryItem("find apple", "success ")], "pick up apple", True, "success ", "holding apple"
        )
        for _ in range(3)
    ]
    try:
        scores = judge.score(reqs)
    finally:
        judge.close()
    assert scores == [4.0, None, 2.5]
    text = server.requests[0]["messages"][0]["content"]
    assert "Goal Progress (1-5)" in text and "Step: pick up apple" in text and "holding apple" in text
    assert ep.instruction in text


def test_a_broken_lane_is_its_own_recorded_failure(chat_server, reply_cls) -> None:
    server = chat_server(lambda body, i: reply_cls("Action: find\nObject: apple"))
    policy = OpenAIPolicy(model="m", base_url=server.url, **FAST)
    try:
        outs = policy.act([_input("ok", lane=0), _input("broken", lane=1, image="not an image")])
    finally:
        policy.close()
    assert outs[0].step == "find apple"
    assert outs[1].step == "" and outs[1].error.startswith("openai policy: AttributeError")
