"""What votabench writes never holds a credential: URL user-info and query values, key values."""

from __future__ import annotations

import pytest

from votabench.runs.records import scrub_secrets
from votabench.runs.redact import redact_url, register_secret, scrub, scrub_text


@pytest.mark.parametrize(
    "url, shown",
    [
        ("http://user:s3cretKEY@host:8000/v1", "http://***@host:8000/v1"),
        ("https://s3cretKEY@host/v1", "https://***@host/v1"),
        ("http://host/v1?key=s3cretKEY&api-version=2024", "http://host/v1?key=***&api-version=***"),
        ("http://host/v1?s3cretKEY", "http://host/v1?***"),
        ("http://host/cb#access_token=s3cretKEY", "http://host/cb#access_token=***"),
        ("http://localhost:8000/v1", "http://localhost:8000/v1"),
        ("http://[::1", "http://[::1"),  # not even a valid URL: still no crash
        ("not a url", "not a url"),
    ],
)
def test_redact_url(url, shown) -> None:
    assert redact_url(url) == shown


def test_option_values_lose_credentials(monkeypatch) -> None:
    monkeypatch.setenv("MY_SERVER_KEY", "k-1234567890-abcdef")
    args = {
        "base_url": "http://u:k-1234567890-abcdef@127.0.0.1:9/v1?key=other-secret-99",
        "api_key_env": "MY_SERVER_KEY",  # names the variable: kept, and its value is now a secret
        "api_key": "plain-secret-value",
        "hf_token": "whatever-it-is",
        "max_tokens": 64,  # not a credential, although it contains "token"
        "system_prompt": "You are a planner. Your key is k-1234567890-abcdef.",
        "extra_body": {"top_k": 20, "authorization": "Bearer x", "note": "sk-abcdefghijklmnop"},
        "stops": ["Object:", "sk-zzzzzzzzzzzzzzzz"],
    }
    out = scrub_secrets(args)
    assert out["base_url"] == "http://***@127.0.0.1:9/v1?key=***"
    assert out["api_key_env"] == "MY_SERVER_KEY" and out["max_tokens"] == 64
    assert "api_key" not in out and "hf_token" not in out
    assert out["system_prompt"] == "You are a planner. Your key is ***."
    assert out["extra_body"] == {"top_k": 20} and out["stops"] == ["Object:"]
    text = repr(out)
    assert "k-1234567890" not in text and "other-secret" not in text and "plain-secret" not in text


def test_environment_credentials_are_masked_everywhere(monkeypatch) -> None:
    monkeypatch.setenv("SOME_SERVICE_API_KEY", "zz-secret-from-env-1")
    monkeypatch.setenv("HF_TOKEN", "hf_tokentokentoken")
    monkeypatch.setenv("OPENAI_API_KEY", "EMPTY")  # vLLM's placeholder: too short to be a secret
    record = {
        "raw": "the key is zz-secret-from-env-1, and hf_tokentokentoken; the list is EMPTY",
        "steps": [{"error": "HTTP 401 at http://user:pw12345678@h/v1?key=zz-secret-from-env-1"}],
        "n": 3,
        "ok": None,
    }
    out = scrub(record)
    assert out["raw"] == "the key is ***, and ***; the list is EMPTY"
    assert out["steps"][0]["error"] == "HTTP 401 at http://***@h/v1?key=***"
    clean = {"raw": "Action: find\nObject: apple", "n": [1, 2]}
    assert scrub(clean) is clean  # nothing to mask: the very same object


def test_registered_secrets_are_masked_in_any_text() -> None:
    register_secret("registered-key-abcdef")
    register_secret("short")  # ignored: placeholders are not secrets
    assert scrub_text("echo: Bearer registered-key-abcdef!") == "echo: Bearer ***!"
    assert scrub_text("a short word") == "a short word"
    assert scrub_text("url-encoded registered-key-abcdef%21") == "url-encoded ***%21"
