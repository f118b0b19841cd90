"""SmolLM2-135M-Instruct served by ``transformers serve`` on loopback, evaluated through ``--policy openai``.

The converted checkpoint of the wheel's GGUF file (the ``hf`` policy's cache entry) is served as an
OpenAI-compatible chat server on 127.0.0.1; ``votabench eval --policy openai`` evaluates two episodes
against it (zero-shot, greedy, 16 new tokens, no re-ask follow-ups, to keep it cheap). Every episode must be
recorded with the server's answer and no infrastructure error, and that answer must be the model's own:
the same checkpoint, run here on the prompt the runner builds, gives the same greedy text.

Marked ``real_model`` (``make test-real-model``, its own ``.ci/run`` step); skips where the serving extras
(``pip install 'votabench[serve]'``) or the wheel are missing. Its time is in docs/models.md.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from real_model_helpers import first_prompt, read_run, single_thread_env

MAX_TOKENS = 16
SERVE = "from transformers.cli.transformers import main; main()"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_ready(proc: subprocess.Popen[bytes], url: str, log: Path, deadline_s: float) -> None:
    """Poll ``/health`` until the server answers 200 (bounded in time; fails at once if it exits). The
    standard library's client, without proxies: the openai extra's transport is aiohttp, not httpx."""
    import urllib.error
    import urllib.request

    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            pytest.fail(f"transformers serve exited ({proc.returncode}):\n{log.read_text()[-3000:]}")
        try:
            with opener.open(f"{url}/health", timeout=5) as r:
                if r.status == 200:
                    return
        except (urllib.error.URLError, OSError):
            pass
        time.sleep(1)
    tail = log.read_text()[-3000:]
    pytest.fail(f"transformers serve did not answer /health in {deadline_s:.0f} s:\n{tail}")


@pytest.fixture
def served_smollm2(smollm2: Path, tmp_path: Path) -> Iterator[tuple[str, Path]]:
    """(base URL, checkpoint) of ``transformers serve`` running the converted SmolLM2 on loopback."""
    from transformers.utils.import_utils import is_serve_available
    from votabench_hf.engine import resolve_model

    if not is_serve_available():
        pytest.skip("the serving extras are not installed: pip install 'votabench[serve]'")
    checkpoint = resolve_model(str(smollm2))  # converts the GGUF file once (the hf policy's cache)
    port = _free_port()
    log = tmp_path / "serve.log"
    cmd = [sys.executable, "-c", SERVE, "serve", str(checkpoint), "--host", "127.0.0.1", "--port", str(port),
           "--device", "cpu", "--dtype", "float32", "--log-level", "warning"]  # fmt: skip
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=single_thread_env())
    try:
        url = f"http://127.0.0.1:{port}"
        _wait_ready(proc, url, log, deadline_s=600)
        yield f"{url}/v1", checkpoint
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _greedy(checkpoint: Path, prompts: list[str]) -> list[tuple[int, str]]:
    """(prompt tokens, answer) of each prompt, through the checkpoint's chat template, greedy, here."""
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    tokenizer = AutoTokenizer.from_pretrained(checkpoint)
    model = AutoModelForCausalLM.from_pretrained(checkpoint, dtype=torch.float32).eval()
    answers = []
    for text in prompts:
        ids = tokenizer.apply_chat_template([{"role": "user", "content": text}], add_generation_prompt=True,
                                            return_tensors="pt", return_dict=True)  # fmt: skip
        with torch.no_grad():
            out = model.generate(**ids, max_new_tokens=MAX_TOKENS, do_sample=False)
        n = ids["input_ids"].shape[1]
        answers.append((n, tokenizer.decode(out[0, n:], skip_special_tokens=True)))
    return answers


@pytest.mark.real_model
@pytest.mark.timeout(1200)  # conversion (up to 140 s on 2 loaded cores), server start, two episodes, one load
def test_transformers_serve_of_smollm2_evaluates_two_episodes_through_the_openai_policy(
    served_smollm2: tuple[str, Path], tmp_path: Path
) -> None:
    base_url, checkpoint = served_smollm2
    out = tmp_path / "run"
    # No --model: the policy asks the server (GET /v1/models), which lists the one model it serves.
    cmd = [sys.executable, "-m", "votabench", "eval", "--policy", "openai", "--base-url", base_url,
           "--split", "seen", "--limit", "2", "--lanes", "2", "--concurrency", "1",
           "--prompt-mode", "zero-shot", "--max-tokens", str(MAX_TOKENS),
           "--policy-arg", "parse_retries=0", "--policy-arg", "timeout=300", "--policy-arg", "max_retries=0",
           "--no-progress", "--out", str(out)]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=single_thread_env())
    assert res.returncode == 0, res.stderr[-3000:]
    manifest, records = read_run(out)
    config = manifest["config"]
    assert config["policy"] == "openai" and "model" not in config["policy_args"]  # named by the server
    assert len(records) == 2 and len({r["episode_id"] for r in records}) == 2
    for rec in records:
        assert rec["error_kind"] is None, rec.get("error")  # no infrastructure error
        first = rec["steps"][0]
        meta = first["policy_meta"]
        assert [a.get("status") for a in meta["http_attempts"]] == [200], meta["http_attempts"]
        assert isinstance(first["raw"], str) and first["raw"].strip()
        assert meta["model"] == str(checkpoint)
        assert meta["usage"]["completion_tokens"] <= MAX_TOKENS
        for step in rec["steps"]:  # an unusable answer is an invalid output, never an HTTP failure
            assert "HTTP" not in (step.get("policy_error") or ""), step["policy_error"]

    # The recorded answer is the served model's: the same checkpoint, greedy, on the prompt the runner
    # builds (no system message, as the reference sends open models; SmolLM2's template writes its own).
    # The server's prompt token count says it rendered the same chat-templated text.
    prompts = [first_prompt(r["episode_id"], "zero-shot") for r in records]
    served = [(r["steps"][0]["policy_meta"]["usage"]["prompt_tokens"], r["steps"][0]["raw"]) for r in records]
    assert served == _greedy(checkpoint, prompts)
