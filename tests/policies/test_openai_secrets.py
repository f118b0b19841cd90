"""No credential reaches a file or a message of a run, even when the server echoes it back."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("aiohttp", reason="the [openai] extra is not installed")

from typer.testing import CliRunner

from votabench.cli.main import app

KEY = "sk" + "-live-0123456789abcdef"  # built so that secret scanners do not flag this fake key
URL_PASSWORD = "urlpass-9876543210"
QUERY_KEY = "querykey-1357924680"
DONE = "Reasoning: finished.\nAction: done\nObject: none"


def _secrets_in(text: str) -> list[str]:
    return [s for s in (KEY, URL_PASSWORD, QUERY_KEY, "dXJscGFzcy05") if s in text]


@pytest.mark.parametrize("userinfo", [True, False], ids=["basic-auth-in-url", "bearer-key"])
def test_a_server_echoing_the_key_leaves_no_trace_in_the_run(
    chat_server, reply_cls, tmp_path: Path, monkeypatch, userinfo: bool
) -> None:
    monkeypatch.setenv("MY_LLM_KEY", KEY)
    R = reply_cls

    def responder(body: dict[str, Any], index: int) -> Any:
        kind = index % 3
        if kind == 0:  # the answer quotes the Authorization header
            return R(DONE, echo_auth=True)
        if kind == 1:  # an error body quoting it (401: not retried, recorded as the step's error)
            return R(status=401, echo_auth=True)
        return R(f"Action: find\nObject: apple\nMy key is {KEY}, the query key {QUERY_KEY}")

    server = chat_server(responder)
    host = server.url.split("://", 1)[1]
    base = f"http://{f'alice:{URL_PASSWORD}@' if userinfo else ''}{host}?key={QUERY_KEY}"
    out = tmp_path / "run"
    result = CliRunner().invoke(
        app,
        ["eval", "--policy", "openai", "--split", "seen", "--limit", "6", "--model", "m",
         "--base-url", base, "--prompt-mode", "zero-shot", "--out", str(out), "--no-progress",
         "--policy-arg", "api_key_env=MY_LLM_KEY", "--policy-arg", "backoff=0.01",
         "--policy-arg", f"system_prompt=Plan well. (internal key {KEY})"],
    )  # fmt: skip
    assert result.exit_code == 3, result.output  # the 401s are infra errors: the run is incomplete
    # The credentials did reach the server (so the test is not vacuous) ...
    assert any(QUERY_KEY in p for p in server.paths)
    auths = {h.get("Authorization", "") for h in server.headers}
    assert auths and all(a.startswith(("Bearer ", "Basic ")) for a in auths)
    # ... and were echoed back, but no file of the run and no line of output holds them.
    files = sorted(out.rglob("*"))
    assert {f.name for f in files} >= {"manifest.json", "episodes.jsonl", "summary.json"}
    for f in files:
        if f.is_file():
            assert _secrets_in(f.read_text()) == [], f
    assert _secrets_in(result.output) == []
    manifest = (out / "manifest.json").read_text()
    shown = f"http://***@{host}?key=***" if userinfo else f"http://{host}?key=***"
    assert shown in manifest and "MY_LLM_KEY" in manifest
    records = (out / "episodes.jsonl").read_text()
    scheme = "Basic" if userinfo else "Bearer"  # a URL's user-info is sent as Basic auth
    assert f"I was called with Authorization: {scheme} ***" in records
    assert (
        f"you sent Authorization: {scheme} ***" in records and "My key is ***, the query key ***" in records
    )


def test_an_error_line_shows_no_url_credentials(monkeypatch, capsys) -> None:
    from votabench.cli import main

    url = f"http://bob:{URL_PASSWORD}@127.0.0.1:9/v1?key={QUERY_KEY}"
    argv = ["votabench", "eval", "--policy", "openai", "--split", "seen", "--model", "m", "--base-url", url,
            "--limit", "1", "--no-progress", "--out", "/nonexistent-dir/x"]  # fmt: skip
    monkeypatch.setattr("sys.argv", argv)
    with pytest.raises(SystemExit):
        main.main()
    err = capsys.readouterr().err
    assert "cannot reach http://***@127.0.0.1:9/v1?key=***" in err and _secrets_in(err) == []
