"""Keeping credentials out of everything votabench writes: manifests, episode records, logs, error lines.

Secrets come only from the environment (``OPENAI_API_KEY``, or the variable an ``api_key_env`` option
names). Three rules, applied to every string written:

* **Known secret values are replaced** by ``***`` wherever they occur (a server may echo the key back in
  its answer or its error body): the values registered with :func:`register_secret` (the OpenAI client
  registers the key it read), the variables named by ``*_env`` options, and every environment variable
  whose name ends in ``API_KEY``, ``TOKEN``, ``SECRET``, ``PASSWORD``, ``ACCESS_KEY`` or
  ``CREDENTIALS``. Values shorter than :data:`MIN_SECRET_CHARS` characters are not secrets but
  placeholders (vLLM's ``EMPTY``, ``none``): replacing them would rewrite ordinary words.
* **URLs lose their user-info and their query and fragment values**: ``http://user:KEY@host/v1?key=K``
  is written ``http://***@host/v1?key=***``.
* **Options whose name looks like a credential** (``api_key``, ``token``, ``password``, ``auth``, ...)
  are left out of recorded options altogether, and so are values that look like tokens (``sk-...``,
  ``hf_...``, ``ghp_...``, ``Bearer ...``).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping
from typing import Any
from urllib.parse import quote

MASK = "***"
MIN_SECRET_CHARS = 8

_REGISTERED: set[str] = set()
_SECRET_ENV = re.compile(r"(API_?KEY|TOKEN|SECRET|SECRET_KEY|PASSWORD|PASSWD|ACCESS_KEY|CREDENTIALS?)$", re.I)
# Option names that hold credentials. Matched on name parts (split at _ - .), so max_tokens is kept.
_SECRET_PARTS = frozenset(
    {"token", "secret", "password", "passwd", "auth", "authorization", "credential", "credentials", "bearer"}
)
_SECRET_NAME = re.compile(r"(api[_-]?key|access[_-]?key|secret[_-]?key|private[_-]?key)", re.I)
_SECRET_VALUE = re.compile(r"^\s*(sk-|hf_|ghp_|gho_|ghs_|github_pat_|xox[bap]-|bearer\s|basic\s)", re.I)
# A URL is found from its "://": the scheme is looked for in the few characters before it, the rest is
# matched forward once (:func:`_redact_urls`). A pattern starting at every word boundary (as this was)
# rescans a long run of scheme characters ("a.a.a...") from each of them: quadratic in an answer's size.
SCHEME_MAX = 32  # the longest scheme looked for (real ones are short: http, https, git+ssh, ...)
_SCHEME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789+.-")
_URL_REST = re.compile(r"[^\s\"'<>`]+")
_USERINFO = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]*://)[^/?#]*@")
_ITEM_VALUE = re.compile(r"=[^?#&;]+")  # from an item's first "=" to its end: its value
_ITEM_BARE = re.compile(r"(?<=[?#&;])[^?#&;=]+(?=[?#&;]|\Z)")  # an item without "=" (after _ITEM_VALUE)


def register_secret(value: str | None) -> None:
    """Treat ``value`` (an API key read from the environment) as a secret in everything written."""
    global _cached
    if isinstance(value, str) and len(value.strip()) >= MIN_SECRET_CHARS and value.strip() not in _REGISTERED:
        _REGISTERED.add(value.strip())
        _cached = None


def register_env_options(options: Mapping[str, Any]) -> None:
    """Register the values of the environment variables that ``*_env`` options name (``api_key_env``)."""
    for key, name in options.items():
        if str(key).lower().endswith("_env") and isinstance(name, str) and name:
            register_secret(os.environ.get(name))


# secret_values() without extras, and the environment it was read from: walking os.environ (a regex per
# variable, twice) cost 0.25 ms per answer scrubbed; comparing the environment's mapping with the copy
# kept here is one C-level dict comparison. A changed variable or a new registered secret recomputes it.
_cached: tuple[dict[Any, Any], frozenset[str], list[str]] | None = None


def _environment_now() -> dict[Any, Any] | None:
    """The process environment as CPython keeps it (``os.environ._data``); None where it has none."""
    data = getattr(os.environ, "_data", None)
    return data if isinstance(data, dict) else None


def _with_quoted(found: Iterable[str]) -> list[str]:
    out: set[str] = set()
    for v in found:
        out.add(v)
        out.add(quote(v, safe=""))  # as it would appear inside a URL
    return sorted(out, key=len, reverse=True)


def _base_secrets() -> tuple[frozenset[str], list[str]]:
    """The registered and environment secrets: as found, and with their URL-quoted forms, sorted."""
    global _cached
    env = _environment_now()
    cached = _cached
    if cached is not None and env is not None and cached[0] == env:
        return cached[1], cached[2]
    found = set(_REGISTERED)
    for name, value in os.environ.items():
        if _SECRET_ENV.search(name) and len(value.strip()) >= MIN_SECRET_CHARS:
            found.add(value.strip())
    raw, values = frozenset(found), _with_quoted(found)
    if env is not None:
        _cached = (dict(env), raw, values)
    return raw, values


def secret_values(extra: Iterable[str | None] = ()) -> list[str]:
    """Every value to mask, longest first (so a key containing another is masked whole): the registered
    secrets, the environment's, and ``extra``. Cached until the environment or the registered set
    changes (a fresh list each call: callers may keep or change it)."""
    raw, values = _base_secrets()
    more = {v.strip() for v in extra if isinstance(v, str) and len(v.strip()) >= MIN_SECRET_CHARS}
    if more <= raw:
        return list(values)
    return _with_quoted(raw | more)


def redact_url(url: str) -> str:
    """``url`` without user-info and with every query and fragment value masked."""
    if not isinstance(url, str) or "://" not in url:
        return url
    out = _USERINFO.sub(lambda m: m.group(1) + MASK + "@", url, count=1) if "@" in url else url
    cut = min((i for i in (out.find("?"), out.find("#")) if i >= 0), default=-1)
    if cut < 0:
        return out
    head, tail = out[:cut], out[cut:]
    # Each item of the query and fragment: ``key=value`` keeps its key; a bare ``value`` is masked whole.
    # (Literal replacements: a template with a group is expanded in Python, once per item.)
    return head + _ITEM_BARE.sub(MASK, _ITEM_VALUE.sub("=" + MASK, tail))


# Query keys that carry credentials in the wild (Google's ?key=, signed URLs' ?sig=, Azure's ?code=).
_CREDENTIAL_KEYS = frozenset({"key", "sig", "signature", "code", "sas"})


def url_identity(url: str) -> str:
    """``url`` as it tells one server or deployment from another, with no secret in it: no user-info;
    each query or fragment value replaced by a short digest (another ``api-version`` or deployment
    gives another URL; the value is not written), or by ``***`` where the key names a credential or the
    value looks like a token (a rotated key leaves the identity as it was). (Registered secrets are not
    the test: the OpenAI client registers every long query value of its URL, ``api-version`` too.)"""
    import hashlib
    from urllib.parse import unquote_plus

    if not isinstance(url, str) or "://" not in url:
        return url
    out = _USERINFO.sub(lambda m: m.group(1), url, count=1) if "@" in url else url
    cut = min((i for i in (out.find("?"), out.find("#")) if i >= 0), default=-1)
    if cut < 0:
        return out
    parts = [out[:cut]]
    for sep, item in re.findall(r"([?#&;])([^?#&;]*)", out[cut:]):
        key, eq, value = item.partition("=")
        if not eq:  # a bare item is a value
            key, value = "", key
        name, plain = unquote_plus(key), unquote_plus(value)
        shown = f"{sep}{key}=" if eq else sep
        if not value:
            parts.append(sep + item)
        elif is_secret_name(name) or name.lower() in _CREDENTIAL_KEYS or looks_like_token(plain):
            parts.append(shown + MASK)
        else:
            digest = hashlib.sha256(f"votabench-url\0{name}\0{plain}".encode()).hexdigest()[:12]
            parts.append(f"{shown}sha256:{digest}")
    return "".join(parts)


def scrub_text(text: str, secrets: list[str] | None = None) -> str:
    """``text`` with known secret values masked and every URL in it redacted."""
    if not isinstance(text, str) or not text:
        return text
    for s in secret_values() if secrets is None else secrets:
        if s in text:
            text = text.replace(s, MASK)
    if "://" in text:
        text = _redact_urls(text)
    return text


def _scheme_start(text: str, at: int, floor: int) -> int | None:
    """Where the scheme of the ``://`` at ``at`` starts: the first ASCII letter of the run of scheme
    characters before it (at most :data:`SCHEME_MAX` of them, none before ``floor``); None without one."""
    i, lo = at, max(floor, at - SCHEME_MAX)
    while i > lo and text[i - 1] in _SCHEME_CHARS:
        i -= 1
    while i < at and not ("a" <= text[i] <= "z" or "A" <= text[i] <= "Z"):
        i += 1
    return i if i < at else None


def _redact_urls(text: str) -> str:
    """``text`` with every URL passed through :func:`redact_url`, in one pass: each ``://`` is found with
    ``str.find``, its scheme within :data:`SCHEME_MAX` characters before it, its rest matched once."""
    parts: list[str] = []
    done = 0  # text[:done] is in parts already
    at = text.find("://")
    while at >= 0:
        rest = _URL_REST.match(text, at + 3)
        start = _scheme_start(text, at, done) if rest is not None else None
        if rest is None or start is None:
            at = text.find("://", at + 3)
            continue
        parts += (text[done:start], redact_url(text[start : rest.end()]))
        done = rest.end()
        at = text.find("://", done)
    return "".join((*parts, text[done:])) if parts else text


def scrub(obj: Any, secrets: list[str] | None = None) -> Any:
    """``obj`` (JSON-like: dicts, lists, strings) with :func:`scrub_text` applied to every string value;
    the very same object when nothing needed masking (so callers can skip re-validation)."""
    if secrets is None:
        secrets = secret_values()
    if not isinstance(obj, str) and _nothing_to_scrub(obj, secrets):
        return obj
    return _scrub(obj, secrets)


# Characters json.dumps(ensure_ascii=False) escapes: a secret holding one would not appear verbatim.
_JSON_ESCAPED = re.compile(r'["\\\x00-\x1f]')


def _nothing_to_scrub(obj: Any, secrets: list[str]) -> bool:
    """Whether no string in ``obj`` holds a secret or a URL, decided on its JSON text in one C pass (a
    record's walk costs 2 ms): every string appears there verbatim but for the characters JSON escapes,
    which no secret checked this way holds. False (walk it) whenever that cannot be decided."""
    if any(_JSON_ESCAPED.search(s) for s in secrets):
        return False
    try:
        blob = json.dumps(obj, ensure_ascii=False, check_circular=False)
    except (TypeError, ValueError, RecursionError):
        return False
    return "://" not in blob and not any(s in blob for s in secrets)


def _scrub(obj: Any, secrets: list[str]) -> Any:
    if isinstance(obj, str):
        return scrub_text(obj, secrets)
    if isinstance(obj, Mapping):
        items = {k: _scrub(v, secrets) for k, v in obj.items()}
        return obj if all(items[k] is v for k, v in obj.items()) else items
    if isinstance(obj, (list, tuple)):
        seq = [_scrub(v, secrets) for v in obj]
        if all(a is b for a, b in zip(seq, obj, strict=True)):
            return obj
        return seq if isinstance(obj, list) else tuple(seq)
    return obj


def is_secret_name(name: str) -> bool:
    """Whether an option named ``name`` holds a credential (``api_key``, ``hf_token``; not ``max_tokens``)."""
    n = str(name)
    if n.lower().endswith("_env"):  # names an environment variable: not the secret itself
        return False
    parts = set(re.split(r"[_\-.\s]+", n.lower()))
    return bool(parts & _SECRET_PARTS) or bool(_SECRET_NAME.search(n))


def looks_like_token(value: Any) -> bool:
    return isinstance(value, str) and bool(_SECRET_VALUE.match(value))


def scrub_options(args: Mapping[str, Any]) -> dict[str, Any]:
    """Options as recorded: credential-named keys and token-like values left out, nested dicts too; every
    other string scrubbed (URLs redacted, known secret values masked)."""
    register_env_options(args)
    secrets = secret_values()

    def clean(value: Any) -> Any:
        if isinstance(value, Mapping):
            return {
                k: clean(v)
                for k, v in value.items()
                if not is_secret_name(str(k)) and not looks_like_token(v)
            }
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value if not looks_like_token(v)]
        return scrub(value, secrets)

    cleaned: dict[str, Any] = clean(args)  # a Mapping cleans to a dict
    return cleaned
