"""What votabench writes never holds a credential: URL user-info and query values, key values."""

from __future__ import annotations

import pytest

from votabench.runs.records import scrub_secrets
from votabench.runs.redact import redact_url, register_secret, scrub, scrub_text, secret_values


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


def test_the_cached_secret_list_follows_the_environment_and_registrations(monkeypatch) -> None:
    """secret_values() is cached (issue 23.1): a variable set, changed or removed after a first call, and
    a secret registered after it, are seen by the next call all the same."""
    monkeypatch.delenv("CACHE_TEST_API_KEY", raising=False)
    first = secret_values()
    assert "cache-value-1234" not in first
    monkeypatch.setenv("CACHE_TEST_API_KEY", "cache-value-1234")
    assert "cache-value-1234" in secret_values()
    assert scrub_text("x cache-value-1234 y") == "x *** y"
    monkeypatch.setenv("CACHE_TEST_API_KEY", "cache-value-5678")
    now = secret_values()
    assert "cache-value-5678" in now and "cache-value-1234" not in now
    monkeypatch.delenv("CACHE_TEST_API_KEY")
    assert "cache-value-5678" not in secret_values()
    register_secret("registered/after-the-cache")
    assert {"registered/after-the-cache", "registered%2Fafter-the-cache"} <= set(secret_values())
    extra = secret_values(["an-extra-secret-9"])
    assert "an-extra-secret-9" in extra and "an-extra-secret-9" not in secret_values()
    secret_values().clear()  # a caller's copy: the cache is untouched
    assert "registered/after-the-cache" in secret_values()


def test_registered_secrets_are_masked_in_any_text() -> None:
    register_secret("registered-key-abcdef")
    register_secret("short")  # ignored: placeholders are not secrets
    assert scrub_text("echo: Bearer registered-key-abcdef!") == "echo: Bearer ***!"
    assert scrub_text("a short word") == "a short word"
    assert scrub_text("url-encoded registered-key-abcdef%21") == "url-encoded ***%21"


# ------------------------------------------------------------------ linear scrubbing (issue 21, item 3)
MIB = 1 << 20
HOSTILE = {
    # The old URL pattern started at every word boundary and ran over the whole 'a.a.a…' run each time.
    "dots-then-url": "a." * (MIB // 2) + " http://h/v1?key=s3cretKEY",
    "dots-glued-to-url": "a." * (MIB // 2) + "http://h/v1?key=s3cretKEY",
    "schemes-without-a-rest": "abc:// " * (MIB // 7),
    "separators-without-a-scheme": " ://" * (MIB // 4),
    "many-urls": "http://h?k=v " * (MIB // 13),
    "one-url-many-items": "http://h?" + "&a" * (MIB // 2),
    "one-long-userinfo": "http://" + "a" * MIB,
}


@pytest.mark.parametrize("shape", list(HOSTILE))
def test_scrubbing_is_linear_on_texts_made_to_be_costly(shape: str) -> None:
    import time

    text = HOSTILE[shape]
    t0 = time.perf_counter()
    out = scrub_text(text)
    elapsed = time.perf_counter() - t0
    assert "s3cretKEY" not in out
    assert elapsed < 10.0, elapsed  # 0.5 s at most on the 2-core machine; the old pattern took hours


@pytest.mark.parametrize(
    "text, shown",
    [
        ("see https://h/v1?key=s3cretKEY.", "see https://h/v1?key=***"),
        ("(http://u:pw@h/c?d=e)", "(http://***@h/c?d=***"),
        ('"url": "http://h/v1?k=s3cretKEY", x', '"url": "http://h/v1?k=***", x'),
        ("git+ssh://u:pw@h/r and ws://h/?t=1", "git+ssh://***@h/r and ws://h/?t=***"),
        ("1a.b://h?k=v", "1a.b://h?k=***"),  # the scheme starts at its first letter
        ("_http://h?k=s3cretKEY", "_http://h?k=***"),  # no word boundary needed
        ("x" * 40 + "http://h?k=s3cretKEY", "x" * 40 + "http://h?k=***"),  # a run longer than a scheme
        ("a :// b and ://h?k=v", "a :// b and ://h?k=v"),  # no scheme: not a URL
    ],
)
def test_urls_in_text_are_found_as_before(text: str, shown: str) -> None:
    assert scrub_text(text) == shown


def test_url_identity_keeps_what_tells_servers_apart_and_no_secret() -> None:
    from votabench.runs.redact import url_identity

    a = url_identity("https://u:pw12345678@h:8000/v1?api-version=2024-02-01&key=AIzaSECRET&t=sk-abcdefgh")
    assert a.startswith("https://h:8000/v1?api-version=sha256:") and a.endswith("&key=***&t=***")
    assert "pw12345678" not in a and "2024-02-01" not in a and "AIzaSECRET" not in a
    assert url_identity("https://h:8000/v1?api-version=2024-06-01&key=AIzaSECRET&t=sk-abcdefgh") != a
    rotated = url_identity("https://h:8000/v1?api-version=2024-02-01&key=ROTATED1&t=sk-rotated99")
    assert rotated == a  # another key, same server
    bare = url_identity("http://h/v1?BARESECRET")
    assert bare.startswith("http://h/v1?sha256:") and "BARESECRET" not in bare  # a bare item is a value
    assert url_identity("http://h/v1") == "http://h/v1"


# --------------------------------------------------------- the one-pass check before the walk (issue 23)
@pytest.mark.parametrize(
    "secret",
    ["plain-secret-value-123", 'quote"inside-secret', "back\\slash-secret-1", "tab\tin-the-secret-1"],
)
def test_records_are_scrubbed_wherever_the_secret_sits(secret: str) -> None:
    register_secret(secret)
    deep = {"steps": [{"raw": "ok", "meta": {"usage": [1, 2.5, None, True], "echo": f"key {secret}!"}}]}
    out = scrub(deep)
    assert out["steps"][0]["meta"]["echo"] == "key ***!" and out["steps"][0]["meta"]["usage"] == [
        1,
        2.5,
        None,
        True,
    ]
    assert scrub({"error": "see https://u:pw@h/x?token=abc"})["error"] == "see https://***@h/x?token=***"
    assert scrub([("t", f"in a tuple {secret}")]) == [("t", "in a tuple ***")]
    assert (
        scrub({"k": {1, 2}, "v": f"next to a set {secret}"})["v"] == "next to a set ***"
    )  # JSON cannot hold a set


def test_a_record_with_nothing_to_mask_is_returned_as_the_very_object() -> None:
    register_secret("never-appears-here-123")
    rec = {
        "steps": [{"raw": "Action: find\nObject: apple", "meta": {"usage": {"n": 3}}}],
        "nan": float("nan"),
    }
    assert scrub(rec) is rec
