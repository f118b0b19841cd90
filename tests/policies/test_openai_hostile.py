"""A hostile server, round two (issue 21, items 1, 3 and 8), over a real loopback server.

Compressed answers stay within the answer cap in memory whatever their encoding (stacked and unknown
encodings are refused, a bomb stops at the cap); a long answer made to be costly to scrub is scrubbed in
linear time; redirects and 200s that carry an error object are infrastructure errors (retried, recorded
as infra, the run not complete), and the preflight names a redirecting base URL in one line.
"""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
import time
import tracemalloc
import zlib
from pathlib import Path

import pytest

pytest.importorskip("aiohttp", reason="the [openai] extra is not installed")

from typer.testing import CliRunner
from votabench_openai.client import OpenAIConfigError
from votabench_openai.policy import OpenAIPolicy

from votabench.backends.base import Observation
from votabench.cli.main import app
from votabench.data import load_episodes
from votabench.policies.base import AgentInput

FAST = {"backoff": 0.01, "max_retries": 2, "prompt_mode": "zero-shot", "model": "m", "timeout": 20.0}
ANSWER = "Reasoning: the apple first.\nAction: find\nObject: apple"
CAP = 1 << 20
BOMB = 256 << 20  # what the bombs inflate to: far past the cap, small enough if a regression inflates it


def _input() -> AgentInput:
    obs = Observation(instruction="goal", feedback="", object_words=("apple",), step_index=0)
    return AgentInput(lane=0, episode=load_episodes("seen")[0], observation=obs, history=[])


def _chat_body(content: str) -> bytes:
    choice = {"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}
    return json.dumps({"id": "x", "model": "m", "choices": [choice]}).encode()


def _gzip_of_zeros(n: int) -> bytes:
    """gzip of ``n`` zero bytes, compressed a piece at a time (never ``n`` bytes in memory)."""
    c = zlib.compressobj(9, zlib.DEFLATED, zlib.MAX_WBITS | 16)
    piece = bytes(1 << 20)
    parts = [c.compress(piece) for _ in range(n // len(piece))]
    return b"".join([*parts, c.flush()])


@pytest.fixture(scope="module")
def bomb() -> bytes:
    return _gzip_of_zeros(BOMB)  # about 256 KB


def _act(server_url: str, **kw) -> tuple[object, int]:
    """One step against the server, and the peak of Python memory it took (all threads)."""
    policy = OpenAIPolicy(base_url=server_url, **{**FAST, **kw})
    inp = _input()
    tracemalloc.start()
    try:
        (out,) = policy.act([inp])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
        policy.close()
    return out, peak


# ------------------------------------------------------------------------------ 1: encodings
def test_stacked_gzip_is_refused_without_inflating_it(chat_server, reply_cls, bomb) -> None:
    body = gzip.compress(bomb)  # about 1 KB on the wire, 256 MiB after two inflations
    server = chat_server(lambda b, i: reply_cls(body=body, headers={"Content-Encoding": "gzip, gzip"}))
    out, peak = _act(server.url)
    assert out.step == "" and "stacked Content-Encoding 'gzip, gzip'" in out.error
    assert out.infra  # the server's fault: retried, then an infra error (the run is not complete)
    assert len(server.requests) == FAST["max_retries"] + 1
    assert peak < 16 << 20, peak  # httpx's own decoder took 256 MiB at once here


def test_a_gzip_bomb_stops_at_the_cap_and_memory_stays_near_it(chat_server, reply_cls, bomb) -> None:
    server = chat_server(lambda b, i: reply_cls(body=bomb, headers={"Content-Encoding": "gzip"}))
    out, peak = _act(server.url)
    assert out.step == "" and f"longer than {CAP} bytes" in out.error and not out.infra
    assert len(server.requests) == 1  # an over-size answer is not retried
    assert peak < 16 << 20, peak  # the cap and one bounded piece, not a chunk's whole inflation


@pytest.mark.parametrize("encoding", ["br", "zstd", "compress", "gzip, br"])
def test_encodings_not_asked_for_are_refused(chat_server, reply_cls, encoding) -> None:
    server = chat_server(lambda b, i: reply_cls(body=b"\x00" * 64, headers={"Content-Encoding": encoding}))
    out, _ = _act(server.url)
    assert out.step == "" and "Content-Encoding" in out.error and out.infra
    assert server.headers[0]["Accept-Encoding"] == "gzip, deflate"  # only what the client can bound


@pytest.mark.parametrize(
    "encoding, encode",
    [
        ("gzip", gzip.compress),
        ("deflate", zlib.compress),  # zlib-wrapped, as the standard says
        ("deflate", lambda d: zlib.compress(d)[2:-4]),  # raw deflate, as some servers send it
        ("identity", lambda d: d),
    ],
    ids=["gzip", "deflate", "raw-deflate", "identity"],
)
def test_compressed_answers_decode(chat_server, reply_cls, encoding, encode) -> None:
    body = encode(_chat_body(ANSWER))
    server = chat_server(lambda b, i: reply_cls(body=body, headers={"Content-Encoding": encoding}))
    out, _ = _act(server.url)
    assert out.error is None and out.step == "find apple"


def test_a_corrupt_gzip_body_is_an_infra_error(chat_server, reply_cls) -> None:
    server = chat_server(
        lambda b, i: reply_cls(body=b"not gzip at all", headers={"Content-Encoding": "gzip"})
    )
    out, _ = _act(server.url)
    assert "does not decode" in out.error and out.infra


# ------------------------------------------------------------------------------ 3: scrubbing
def test_an_answer_made_to_be_costly_to_scrub_is_scrubbed_in_linear_time(chat_server, reply_cls) -> None:
    # 'a.a.a…' then one URL: the old pattern rescanned the run from every 'a' (160 KB took 24 s).
    answer = "a." * 400_000 + " http://h/v1?key=echoed-secret-123 \nAction: find\nObject: apple"  # 800 KB
    server = chat_server(lambda b, i: reply_cls(answer))
    t0 = time.perf_counter()
    out, _ = _act(server.url, parse_retries=0)
    elapsed = time.perf_counter() - t0
    assert out.step == "find apple" and "echoed-secret" not in out.raw and "key=***" in out.raw
    assert elapsed < 15.0, elapsed  # quadratic: hours


# ------------------------------------------------------------------------------ 8: redirects, error bodies
@pytest.mark.parametrize("status", [302, 307])
def test_a_redirect_is_an_infra_error_retried_not_the_models_output(chat_server, reply_cls, status) -> None:
    where = {"Location": "https://127.0.0.1:1/v1/chat/completions?key=location-secret-9"}
    server = chat_server(lambda b, i: reply_cls(status=status, body=b"", headers=where))
    out, _ = _act(server.url)
    assert out.step == "" and out.infra and len(server.requests) == FAST["max_retries"] + 1
    assert f"HTTP {status} redirect (HTTP {status} to 'https://127.0.0.1:1/v1/chat/completions?key=***')" in (
        out.error
    )
    assert "--base-url" in out.error and "location-secret" not in json.dumps(out.meta) + out.error


@pytest.mark.parametrize(
    "error, retried, infra",
    [
        ({"code": 429, "message": "rate limited upstream"}, True, True),
        ({"code": "503", "message": "overloaded"}, True, True),
        ({"code": "rate_limit_exceeded", "message": "slow down"}, True, True),  # no HTTP code: infra
        ({"message": "upstream failed"}, True, True),
        ("upstream failed", True, True),
        ({"code": 401, "message": "bad key"}, False, True),
        ({"code": 400, "message": "prompt too long"}, False, False),  # the request's fault, as a 400
    ],
)
def test_a_200_carrying_an_error_object_is_not_an_answer(chat_server, reply_cls, error, retried, infra):
    body = json.dumps({"error": error}).encode()
    server = chat_server(lambda b, i: reply_cls(body=body))
    out, _ = _act(server.url)
    assert out.step == "" and "HTTP 200 with an error object instead of an answer" in out.error
    assert out.infra is infra
    assert len(server.requests) == (FAST["max_retries"] + 1 if retried else 1)
    assert "retries" not in out.meta  # no remap/regen follow-up quoting an error as the model's answer


def test_an_error_object_in_a_follow_up_makes_the_step_an_infra_error(chat_server, reply_cls) -> None:
    error = json.dumps({"error": {"code": 429, "message": "rate limited"}}).encode()
    # The first answer needs a regen follow-up; the server fails that one.
    server = chat_server(lambda b, i: reply_cls("no idea") if i == 0 else reply_cls(body=error))
    out, _ = _act(server.url)
    assert out.infra and out.step == "" and "follow-up request failed" in out.error


def _eval(url: str, out: Path, *args: str):
    return CliRunner().invoke(app, [
        "eval", "--policy", "openai", "--split", "seen", "--model", "M", "--base-url", url,
        "--prompt-mode", "zero-shot", "--policy-arg", "max_retries=1", "--policy-arg", "backoff=0.01",
        "--no-progress", "--out", str(out), *args])  # fmt: skip


def test_eval_against_redirects_and_error_bodies_is_not_complete(chat_server, reply_cls, tmp_path) -> None:
    error = json.dumps({"error": {"code": 429, "message": "rate limited"}}).encode()
    where = {"Location": "https://127.0.0.1:1/v1/chat/completions"}
    replies = [reply_cls(status=307, body=b"", headers=where), reply_cls(body=error)]
    server = chat_server(lambda b, i: replies[i % 2])
    r = _eval(server.url, tmp_path / "run", "--limit", "4", "--max-infra-errors", "0")
    assert r.exit_code == 3, r.output  # infra errors: not the model's results
    recs = [json.loads(x) for x in (tmp_path / "run" / "episodes.jsonl").read_text().splitlines()]
    assert len(recs) == 4 and all(x["error_kind"] == "infra" for x in recs)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert not summary["complete"] and summary["n_infra_errors"] == 4


@pytest.mark.parametrize("status", [301, 302, 307, 308])
def test_the_preflight_names_a_redirecting_base_url(chat_server, reply_cls, status) -> None:
    server = chat_server(lambda b, i: reply_cls(ANSWER))
    server.models_status = status
    server.models_headers = {"Location": "https://127.0.0.1:1/v1/models?key=location-secret-9"}
    with pytest.raises(OpenAIConfigError) as e:
        OpenAIPolicy(base_url=server.url, **FAST)
    msg = str(e.value)
    assert msg == (
        f"{server.url} redirects (HTTP {status} to 'https://127.0.0.1:1/v1/models?key=***'); votabench "
        "does not follow redirects: give the address it redirects to as --base-url"
    )
    assert server.requests == []  # no chat request was sent


def test_eval_at_a_redirecting_base_url_is_one_line_and_no_run_folder(chat_server, reply_cls, tmp_path):
    server = chat_server(lambda b, i: reply_cls(ANSWER))
    server.models_status = 307
    server.models_headers = {"Location": "https://127.0.0.1:1/v1/models"}
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "votabench", "eval", "--policy", "openai", "--split", "seen", "--limit",
         "2", "--model", "M", "--base-url", server.url, "--no-progress", "--out", str(out)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert p.returncode == 2 and "Traceback" not in p.stderr + p.stdout, p.stderr
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "redirects (HTTP 307 to 'https://127.0.0.1:1/v1/models')" in lines[0], lines
    assert not out.exists() and server.requests == []
