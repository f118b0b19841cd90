"""An async chat-completions client for OpenAI-compatible servers (vLLM, SGLang, OpenAI), used from sync code.

The runner calls policies synchronously, once per step with all active lanes. This client owns an
asyncio loop on a background thread with one pooled ``aiohttp.ClientSession``; ``run(coros)`` submits a
step's requests there and waits, so all lanes are in flight together, at most ``concurrency`` at once.
Each request is retried on 429, 5xx, timeouts and connection errors, with exponential backoff and
jitter (``Retry-After`` is honoured, capped). Failures come back as :class:`ChatResult` with ``error``
set, never as exceptions, so one bad lane cannot sink a step. The API key is read from the environment
and only ever placed in the ``Authorization`` header: it is in no repr, log line or result, and answers
or error bodies that echo it have it masked (:mod:`votabench.runs.redact`), as have URLs their user-info.

Bounds: ``timeout`` is a total deadline per HTTP attempt (connecting, sending and reading the whole
answer: a server trickling a byte every 2 s cannot hold a request longer), and an answer is read up to
``max_response_bytes`` (1 MiB): a longer one is abandoned unread and the request fails with an error,
not retried (the same request would get the same answer), so it is never stored nor sent back. The cap
holds for compressed answers too: the client asks for ``gzip`` or ``deflate`` and inflates the body
itself, chunk by chunk, never more than the cap (a 2 KB ``gzip, gzip`` body can inflate to gigabytes in
one step of a library's own decoder: the transport's is off); stacked or other encodings are refused as
a server fault.

Why aiohttp (issue 23.1): against an instant loopback server a bare loop of the former httpx client was
5-10x slower than a bare aiohttp loop on the same bodies, and slower as concurrency rose (httpcore's
per-request work, a failed ``import sniffio`` several times per request among it); the same client on
aiohttp keeps every bound above (the deadline and the cap are the client's own code, redirects are
never followed, the decoder is off). docs/models.md has the measurements.

Not the model's answer, so infrastructure errors (retried, then recorded as ``infra``: the run is not
complete): no answer, a 429 or 5xx, a redirect (never followed: a POST redirected by 302 would arrive as
a GET, and the key would go wherever it points; the preflight names a redirecting base URL in one line),
an encoding the client did not ask for, and a 200 whose body is an error object instead of choices
(``{"error": {"code": 429, ...}}``, as some proxies answer; an HTTP code in it is treated as that status).

Why not the official ``openai`` SDK (``AsyncOpenAI``; evaluated for issue 12.8, openai 1.x-3.x): it
would replace the retry loop, but cannot keep three behaviours the tests check against hostile servers.
(1) No total deadline per attempt: its ``timeout`` is an ``httpx.Timeout`` of per-phase limits (connect,
read between bytes, write, pool), so a server trickling a byte every 2 s holds a request forever; an
``asyncio`` deadline around ``create()`` bounds all retries together, not each attempt. (2) No size cap
before the body is read: a non-streaming ``create()`` reads the whole body inside ``send`` and then parses
it; a cap can only be forced through a custom transport, whose error the SDK turns into an
``APIConnectionError`` and retries, where an oversized answer must fail at once, unretried. (3) Its
backoff is fixed (0.5 s doubling to 8 s) and ``Retry-After`` is honoured up to a built-in limit; our
``backoff`` / ``max_backoff`` settings would need overriding its private ``_calculate_retry_timeout``.
Secret scrubbing and the infra-error classification could sit on top of its exceptions, but with (1) and
(2) missing the hand-written client stays.
"""

from __future__ import annotations

import asyncio
import base64
import io
import json
import os
import random
import threading
import time
import weakref
import zlib
from collections.abc import Coroutine, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any, TypeVar

import aiohttp
from pydantic import BaseModel, BeforeValidator, Field, ValidationInfo, field_validator

from votabench.errors import VotabenchError
from votabench.runs.redact import redact_url, register_secret, scrub, scrub_text, url_identity
from votabench.validate import M, validated
from votabench.vocab import parse_bool
from votabench.wording import opt
from votabench.world.png import encode_png

T = TypeVar("T")
DEFAULT_BASE_URL = "https://api.openai.com/v1"
DEFAULT_MAX_RESPONSE_BYTES = 1 << 20
RETRY_STATUS = frozenset({408, 409, 429}) | frozenset(range(500, 600))
REDIRECT_STATUS = frozenset(range(300, 400))  # never followed: an infra error, retried
ACCEPT_ENCODING = "gzip, deflate"  # what _Inflate decodes (aiohttp would also offer br when installed)


class OpenAIConfigError(VotabenchError, ValueError):
    """A setting that makes the client unusable (no model, bad URL, ...)."""


class ResponseTooLarge(Exception):
    """An answer longer than ``max_response_bytes``; it is dropped unread."""


class BadEncoding(Exception):
    """An answer in a ``Content-Encoding`` the client did not ask for (stacked, unknown) or that does not
    decode: the server's fault, an infra error."""


class _Inflate:
    """One ``Content-Encoding`` (gzip or deflate) decoded incrementally, never past a limit per call."""

    def __init__(self, encoding: str) -> None:
        self.encoding = encoding
        self._raw_fallback = encoding == "deflate"  # some servers send raw deflate, without zlib's header
        self._d = zlib.decompressobj(zlib.MAX_WBITS | 16 if encoding == "gzip" else zlib.MAX_WBITS)

    def decode(self, data: bytes, limit: int) -> bytes:
        """At most ``limit`` decoded bytes of ``data``; the rest of ``data`` is never inflated, so a
        caller that finds the limit reached stops without the memory the whole chunk would take."""
        try:
            out = self._d.decompress(data, limit)
        except zlib.error as e:
            if not self._raw_fallback:
                raise BadEncoding(f"the {self.encoding} body does not decode ({e})") from None
            self._raw_fallback = False
            self._d = zlib.decompressobj(-zlib.MAX_WBITS)
            return self.decode(data, limit)
        self._raw_fallback = False
        return out


def _decoder(header: str) -> _Inflate | None:
    """The decoder of a ``Content-Encoding`` value; None for none (or identity)."""
    codings = [c.strip().lower() for c in header.split(",")]
    codings = [c for c in codings if c and c != "identity"]
    shown = repr(header[:60] + ("..." if len(header) > 60 else ""))
    if len(codings) > 1:
        raise BadEncoding(f"stacked Content-Encoding {shown} (the client asked for one of {ACCEPT_ENCODING})")
    if not codings:
        return None
    if codings[0] not in ("gzip", "x-gzip", "deflate"):
        raise BadEncoding(f"Content-Encoding {shown} (the client asked for {ACCEPT_ENCODING})")
    return _Inflate("deflate" if codings[0] == "deflate" else "gzip")


@dataclass
class _Answer:
    status: int
    headers: Mapping[str, str]  # case-insensitive (aiohttp's CIMultiDictProxy)
    content: bytes

    def json(self) -> Any:
        return json.loads(self.content)


@dataclass
class ChatResult:
    """One chat-completions exchange, after retries."""

    contents: list[str | None] = field(default_factory=list)  # one per returned choice
    error: str | None = None
    attempts: list[dict[str, Any]] = field(default_factory=list)  # per HTTP attempt: status/error/latency
    response: dict[str, Any] | None = None  # the final JSON body (choices, usage, id, model)
    latency_s: float = 0.0
    cached: bool | None = None  # from the cache of model calls (None: no cache in use)

    @property
    def content(self) -> str | None:
        return self.contents[0] if self.contents else None

    @property
    def infra(self) -> bool:
        """A failure whose cause is the server or the network, not this request's content or the model's
        answer: no answer, a 429 or 5xx after retries, a redirect, a wrong key or URL (401/403/404), an
        encoding not asked for, a 200 carrying an error object (by its code, when it has an HTTP one).
        Not infra: an over-size answer (the model's output; the same request would repeat it), a 400
        such as a too-long prompt, a 200 whose body is unusable."""
        if self.error is None or not self.attempts:
            return self.error is not None
        last = self.attempts[-1]
        if last.get("too_large"):
            return False
        status = last.get("status")
        if "error_object" in last:  # a 200 that is an error in disguise: its own code decides
            status = _http_code(last["error_object"])
        return (
            status is None or status in RETRY_STATUS or status in REDIRECT_STATUS or status in (401, 403, 404)
        )

    def meta(self) -> dict[str, Any]:
        body = self.response or {}
        out: dict[str, Any] = {"latency_s": round(self.latency_s, 4), "http_attempts": self.attempts}
        for key in ("id", "model", "usage"):
            if key in body:
                out[key] = body[key]
        if self.cached is not None:
            out["cached"] = self.cached
        choices = body.get("choices")
        if isinstance(choices, list) and choices and isinstance(choices[0], dict):
            out["finish_reason"] = choices[0].get("finish_reason")
        return out


def image_data_url(image: Any, fmt: str = "PNG") -> str:
    """A PIL image as a ``data:`` URL (the format chat-completions servers accept for inline images). PNG
    (lossless) goes through :func:`votabench.world.png.encode_png`, about 2x faster than Pillow's encoder."""
    if fmt.upper() == "PNG":
        data = encode_png(image)
    else:
        buf = io.BytesIO()
        if fmt.upper() == "JPEG":
            (image.convert("RGB") if image.mode != "RGB" else image).save(buf, format="JPEG")
        else:
            image.save(buf, format=fmt.upper())
        data = buf.getvalue()
    mime = "jpeg" if fmt.upper() == "JPEG" else fmt.lower()
    return f"data:image/{mime};base64," + base64.b64encode(data).decode("ascii")


class ImageURLs:
    """Data URLs of the images a policy sends, each image object encoded once: a step's request, its HTTP
    retries, a lane retried alone after a failed batch and the collector's samples of one node share the
    encoding. Keyed by the object (checked through a weak reference, so a new image at a recycled address
    is encoded anew), the ``size`` most recent kept. Called on the policy's calling thread, never on the
    client's event loop (where it would hold up every lane's I/O)."""

    def __init__(self, fmt: str = "PNG", size: int = 64) -> None:
        self.fmt, self.size = fmt, size
        self._urls: dict[int, tuple[weakref.ref[Any], str]] = {}
        self.encoded = 0  # images encoded so far (the rest were served from the cache)
        self.threads: set[str] = set()  # names of the threads that encoded (the loop's is never among them)

    def __call__(self, image: Any) -> str:
        key = id(image)
        hit = self._urls.pop(key, None)
        if hit is not None and hit[0]() is image:
            self._urls[key] = hit  # most recent last
            return hit[1]
        url = image_data_url(image, self.fmt)
        self.encoded += 1
        self.threads.add(threading.current_thread().name)
        try:
            self._urls[key] = (weakref.ref(image), url)
        except TypeError:  # not weakly referable: encoded each time
            return url
        while len(self._urls) > self.size:
            del self._urls[next(iter(self._urls))]
        return url


def user_message(
    text: str, image: Any = None, image_format: str = "PNG", urls: ImageURLs | None = None
) -> dict[str, Any]:
    """One user turn: the image first, then the text (the reference's order); plain text without image.
    ``urls`` encodes the image (once per image object); by default it is encoded here."""
    if image is None:
        return {"role": "user", "content": text}
    url = urls(image) if urls is not None else image_data_url(image, image_format)
    return {
        "role": "user",
        "content": [
            {"type": "image_url", "image_url": {"url": url}},
            {"type": "text", "text": text},
        ],
    }


class ClientSettings(BaseModel):
    """The client's numeric settings: strings from the command line (``--policy-arg concurrency=4``) are
    converted, and a bad value is one line naming it (:func:`votabench.validate.validated`)."""

    concurrency: int = Field(8, ge=1)
    timeout: float = 60.0
    max_retries: int = Field(4, ge=0)
    backoff: float = Field(0.5, ge=0)
    max_backoff: float = Field(20.0, ge=0)
    max_response_bytes: int = Field(DEFAULT_MAX_RESPONSE_BYTES, ge=1)

    @field_validator("timeout")
    @classmethod
    def _positive(cls, v: float) -> float:
        if not v > 0:  # also refuses nan
            raise ValueError(f"timeout must be a positive number of seconds, got {v!r}")
        return v


def check(model: type[M], **values: Any) -> M:
    """``model(**values)``, or an :class:`OpenAIConfigError` of one line naming the bad value."""
    return validated(model, OpenAIConfigError, **values)


def _bool(v: Any, info: ValidationInfo) -> bool:
    try:
        return parse_bool(v)  # the project's one vocabulary of booleans (true/false, yes/no, 1/0)
    except ValueError:
        raise ValueError(f"{info.field_name} must be true or false, got {v!r}") from None


Bool = Annotated[bool, BeforeValidator(_bool)]


class RequestSettings(BaseModel):
    """What the ``openai`` policy and judge send with each request (strings from ``--policy-arg`` are
    converted; a bad value is one line naming it)."""

    temperature: float = 0.0
    max_tokens: int = 1024
    send_image: Bool = True


class ChatClient:
    """Chat completions over a pooled async client on a private event-loop thread."""

    def __init__(
        self,
        base_url: str | None = None,
        model: str | None = None,
        *,
        concurrency: int = 8,
        timeout: float = 60.0,
        max_retries: int = 4,
        backoff: float = 0.5,
        max_backoff: float = 20.0,
        api_key_env: str = "OPENAI_API_KEY",
        max_response_bytes: int = DEFAULT_MAX_RESPONSE_BYTES,
    ) -> None:
        self.base_url = (base_url or os.environ.get("OPENAI_BASE_URL") or DEFAULT_BASE_URL).rstrip("/")
        self.shown_url = redact_url(self.base_url)  # for messages: no user-info, no query values
        if not self.base_url.startswith(("http://", "https://")):
            raise OpenAIConfigError(f"base_url must start with http:// or https://, got {self.shown_url!r}")
        self.model = model
        settings = check(
            ClientSettings,
            concurrency=concurrency,
            timeout=timeout,
            max_retries=max_retries,
            backoff=backoff,
            max_backoff=max_backoff,
            max_response_bytes=max_response_bytes,
        )
        self.concurrency, self.timeout = settings.concurrency, settings.timeout
        self.max_retries, self.backoff, self.max_backoff = (
            settings.max_retries,
            settings.backoff,
            settings.max_backoff,
        )
        self.max_response_bytes = settings.max_response_bytes
        self.api_key_env = api_key_env
        # Read once; held only here and in the Authorization header, and masked in everything written.
        self.__api_key = os.environ.get(api_key_env) or None
        # The key, and one in the URL's user-info or query (servers echo URLs in errors), are secrets.
        for secret in (self.__api_key, *_url_secrets(self.base_url)):
            register_secret(secret)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._client: aiohttp.ClientSession | None = None
        self._proxy: str | None = None
        self._sem: asyncio.Semaphore | None = None
        self._model_lock: asyncio.Lock | None = None
        self._listed: list[dict[str, Any]] | None = None  # /models as the preflight read it
        self._lock = threading.Lock()
        # How many requests are in flight right now / at most so far (for tests and progress displays).
        self.in_flight = 0
        self.max_in_flight = 0

    def __repr__(self) -> str:
        return (
            f"ChatClient(base_url={self.shown_url!r}, model={self.model!r}, concurrency={self.concurrency})"
        )

    def endpoint(self, path: str) -> str:
        """``base_url`` with ``/path`` appended to its path (a query string, e.g. an api-version, stays
        at the end where it belongs)."""
        base, q, query = self.base_url.partition("?")
        return f"{base.rstrip('/')}/{path}" + (q + query if q else "")

    # ------------------------------------------------------------------------------------ loop thread
    def _ensure_loop(self) -> asyncio.AbstractEventLoop:
        with self._lock:
            if self._loop is None:
                loop = asyncio.new_event_loop()
                t = threading.Thread(target=loop.run_forever, name="votabench-openai", daemon=True)
                t.start()
                self._loop, self._thread = loop, t
                asyncio.run_coroutine_threadsafe(self._setup(), loop).result()
            return self._loop

    async def _setup(self) -> None:
        # Only encodings _read can inflate within the cap (no Accept-Encoding would get aiohttp's list).
        headers = {"Content-Type": "application/json", "Accept-Encoding": ACCEPT_ENCODING}
        if self.__api_key:
            headers["Authorization"] = f"Bearer {self.__api_key}"
        basic = _basic_auth(self.base_url)
        if basic is not None:  # a URL's user-info is sent as Basic auth (and left out of the URL)
            headers["Authorization"] = basic
        self._proxy = _env_proxy(self.base_url)  # HTTP(S)_PROXY / NO_PROXY, read once (not per request)
        self._client = aiohttp.ClientSession(
            headers=headers,
            # The deadline per attempt is _request's; aiohttp bounds only the connect.
            timeout=aiohttp.ClientTimeout(total=None, connect=min(self.timeout, 10.0)),
            connector=aiohttp.TCPConnector(limit=self.concurrency),
            auto_decompress=False,  # _read inflates, within the cap
            cookie_jar=aiohttp.DummyCookieJar(),
            trust_env=False,  # else a proxy look-up and a netrc read per request (the proxy is above)
        )
        self._sem = asyncio.Semaphore(self.concurrency)
        self._model_lock = asyncio.Lock()

    def run(self, coros: Sequence[Coroutine[Any, Any, T]]) -> list[T]:
        """Run coroutines concurrently on the client's loop and return their results in order."""
        if not coros:
            return []
        loop = self._ensure_loop()

        async def gather() -> list[T]:
            return list(await asyncio.gather(*coros))

        return asyncio.run_coroutine_threadsafe(gather(), loop).result()

    def close(self) -> None:
        with self._lock:
            loop, self._loop = self._loop, None
        if loop is None:
            return
        if self._client is not None:
            asyncio.run_coroutine_threadsafe(self._client.close(), loop).result(timeout=10)
        loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(timeout=10)
        loop.close()

    # ------------------------------------------------------------------------------------ requests
    def preflight(self) -> None:
        """Fail fast, with a clear error, when the server cannot be reached at all (or names no model).

        Only a connection failure is fatal here: a server that answers ``/models`` with an HTTP error may
        still serve chat completions, which then report their own errors per request.
        """

        async def check() -> None:
            assert self._client is not None
            r: _Answer | None = None
            try:
                r = await self._request("GET", self.endpoint("models"), deadline=min(self.timeout, 10.0))
            except (aiohttp.ClientError, asyncio.TimeoutError) as e:
                why = self._clean(f"{type(e).__name__}: {e or 'no answer'}")
                raise OpenAIConfigError(
                    f"cannot reach {self.shown_url} ({why}); is the server "
                    f"running and is {opt('--base-url', 'base_url')} right (it usually ends in /v1)?"
                ) from None
            except (ResponseTooLarge, BadEncoding):
                pass  # it answers: enough for a preflight (each request reports its own trouble)
            if r is not None and r.status in REDIRECT_STATUS:
                raise OpenAIConfigError(
                    f"{self.shown_url} redirects ({self._redirect(r)}); votabench does not follow "
                    "redirects: give the address it redirects to as --base-url"
                )
            self._listed = _model_entries(r)
            if not self.model:
                await self.resolve_model()

        loop = self._ensure_loop()
        asyncio.run_coroutine_threadsafe(check(), loop).result()

    async def resolve_model(self) -> str:
        """The model name: as configured, else the first one the server lists (vLLM serves one)."""
        if self.model:
            return self.model
        assert self._client is not None and self._model_lock is not None
        async with self._model_lock:
            if self.model:  # another lane asked meanwhile
                return self.model
            return await self._list_model()

    async def _list_model(self) -> str:
        assert self._client is not None
        try:
            if self._listed:  # the preflight's reading
                model = str(self._listed[0]["id"])
            else:
                r = await self._request("GET", self.endpoint("models"))
                if r.status != 200:
                    raise ValueError(f"HTTP {r.status}")
                data = r.json().get("data") or []
                model = str(data[0]["id"])
        except (
            aiohttp.ClientError,
            asyncio.TimeoutError,
            ResponseTooLarge,
            BadEncoding,
            ValueError,
            KeyError,
            IndexError,
            TypeError,
            AttributeError,
        ) as e:
            why = self._clean(f"{type(e).__name__}: {e}")
            raise OpenAIConfigError(
                f"no {opt('--model', 'model')} given and {self.shown_url}/models did not name one ({why})"
            ) from None
        self.model = model
        return model

    def resolved(self) -> dict[str, Any]:
        """What decides the answers beyond the options, for a run's manifest (compared on resume): the
        model (as configured, else the one the server lists first), how the server's ``/models``
        describes it (its ``id`` and, as vLLM gives it, the ``root`` checkpoint; None when not listed
        or not read) and the base URL's identity (``$OPENAI_BASE_URL`` too; secrets left out). Call
        :meth:`preflight` first for the server's side."""
        entry = next((m for m in self._listed or () if m.get("id") == self.model), None)
        listing = None if entry is None else {k: entry[k] for k in ("id", "root", "parent") if k in entry}
        return {"model": self.model, "model_listing": listing, "base_url": url_identity(self.base_url)}

    async def chat(self, messages: list[dict[str, Any]], **params: Any) -> ChatResult:
        """POST /chat/completions with retries; never raises for network or server trouble."""
        assert self._client is not None and self._sem is not None
        res = ChatResult()
        t_start = time.perf_counter()
        try:
            model = await self.resolve_model()
        except OpenAIConfigError as e:
            res.error = str(e)
            return res
        body = {"model": model, "messages": messages, **{k: v for k, v in params.items() if v is not None}}
        url = self.endpoint("chat/completions")
        for attempt in range(self.max_retries + 1):
            t0 = time.perf_counter()
            info: dict[str, Any] = {"attempt": attempt + 1}
            retry_after: float | None = None
            too_large = False
            async with self._sem:
                self.in_flight += 1
                self.max_in_flight = max(self.max_in_flight, self.in_flight)
                try:
                    r = await self._request("POST", url, body)
                except asyncio.TimeoutError as e:  # aiohttp's ServerTimeoutError is one too
                    info["error"] = f"timeout after {self.timeout:g}s ({type(e).__name__})"
                except aiohttp.ClientError as e:
                    info["error"] = self._clean(f"connection error ({type(e).__name__}: {e})")
                except ResponseTooLarge as e:
                    info["error"] = f"{e}: abandoned unread (max_response_bytes)"
                    info["too_large"] = True  # the answer's own size, not the server's health
                    too_large = True
                except BadEncoding as e:
                    info["error"] = self._clean(f"undecodable answer: {e}")
                else:
                    info["status"] = r.status
                finally:
                    self.in_flight -= 1
            info["latency_s"] = round(time.perf_counter() - t0, 4)
            res.attempts.append(info)
            if too_large:  # the same request would get the same answer: do not insist
                res.error = info["error"]
                break
            if "status" in info:
                status = info["status"]
                if status == 200:
                    ok = self._read_body(r, res, info)
                    if ok:
                        res.error = None
                        break
                    info["error"] = res.error
                    if "error_object" in info:  # an error in disguise: retried as its code says
                        code = _http_code(info["error_object"])
                        if code is not None and code not in RETRY_STATUS and code not in REDIRECT_STATUS:
                            break
                elif status in REDIRECT_STATUS:
                    info["error"] = res.error = (
                        f"HTTP {status} redirect ({self._redirect(r)}), not followed: give the address "
                        "it redirects to as --base-url"
                    )
                elif status in RETRY_STATUS:
                    info["error"] = res.error = f"HTTP {status}: {self._short_text(r)}"
                    retry_after = _retry_after(r)
                else:  # 4xx other than the retryable ones: the request itself is wrong; do not insist
                    res.error = f"HTTP {status}: {self._short_text(r)}"
                    if status in (401, 403):
                        res.error += f" (check the API key in ${self.api_key_env})"
                    break
            else:
                res.error = info["error"]
            if attempt < self.max_retries:
                await asyncio.sleep(self._delay(attempt, retry_after))
        else:
            res.error = f"{res.error} (gave up after {self.max_retries + 1} attempts)"
        res.latency_s = time.perf_counter() - t_start
        return res

    async def _request(
        self, method: str, url: str, body: dict[str, Any] | None = None, deadline: float | None = None
    ) -> _Answer:
        """One HTTP exchange, bounded in time (``deadline``, default ``timeout``: the whole exchange,
        not each read) and in size (``max_response_bytes``, counted after decompression)."""
        return await asyncio.wait_for(
            self._read(method, url, body), self.timeout if deadline is None else deadline
        )

    async def _read(self, method: str, url: str, body: dict[str, Any] | None) -> _Answer:
        assert self._client is not None
        cap = self.max_response_bytes
        data = None if body is None else json.dumps(body, separators=(",", ":")).encode()
        async with self._client.request(
            method, _without_userinfo(url), data=data, allow_redirects=False, proxy=self._proxy
        ) as r:
            declared = r.headers.get("content-length", "")
            if declared.isdigit() and int(declared) > cap:
                raise ResponseTooLarge(f"the answer has {int(declared)} bytes, more than {cap}")
            decoder = _decoder(r.headers.get("content-encoding", ""))
            buf, n_raw = bytearray(), 0
            # Raw bytes (auto_decompress is off), inflated here a bounded piece at a time: the cap holds
            # after every piece.
            async for chunk in r.content.iter_any():
                n_raw += len(chunk)
                buf += chunk if decoder is None else decoder.decode(chunk, cap - len(buf) + 1)
                if len(buf) > cap or n_raw > cap:
                    raise ResponseTooLarge(f"the answer is longer than {cap} bytes")
            return _Answer(r.status, r.headers, bytes(buf))

    @staticmethod
    def _clean(text: str) -> str:
        """A text as recorded: the registered secrets (this client's key among them) and any URL's
        user-info and query values masked."""
        return scrub_text(text)

    def _redirect(self, r: _Answer) -> str:
        """``HTTP 307 to https://...`` (the target without its secrets, shortened)."""
        where = redact_url(r.headers.get("location", ""))
        where = self._clean(where[:200] + ("..." if len(where) > 200 else ""))
        return f"HTTP {r.status} to {where!r}" if where else f"HTTP {r.status} without a Location"

    def _short_text(self, r: _Answer, n: int = 300) -> str:
        text = r.content[: 4 * n].decode("utf-8", errors="replace")
        text = " ".join(self._clean(text).split())
        return text[:n] + ("..." if len(text) > n or len(r.content) > 4 * n else "")

    def _delay(self, attempt: int, retry_after: float | None) -> float:
        if retry_after is not None:
            return min(retry_after, self.max_backoff)
        base = min(self.max_backoff, self.backoff * (2.0**attempt))
        return base * (0.5 + random.random() / 2)  # jitter: lanes that failed together retry apart

    def _read_body(self, r: _Answer, res: ChatResult, info: dict[str, Any]) -> bool:
        try:
            body = r.json()
            if isinstance(body, dict) and body.get("error") and not body.get("choices"):
                # Proxies answer some failures (a rate limit upstream) with a 200 and an error object.
                err = body["error"]
                code = err.get("code") if isinstance(err, dict) else None
                message = err.get("message") if isinstance(err, dict) else err
                info["error_object"] = code if isinstance(code, (int, str)) else None
                what = f"code {code}: " if code is not None else ""
                shown = " ".join(self._clean(str(message))[:300].split())
                res.error = f"HTTP 200 with an error object instead of an answer ({what}{shown})"
                return False
            choices = body["choices"]
            contents = []
            for c in choices:
                content = (c.get("message") or {}).get("content")
                if isinstance(content, list):  # some servers return content parts
                    content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
                contents.append(content if isinstance(content, str) or content is None else str(content))
        except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as e:
            why = self._clean(f"{type(e).__name__}: {e}")
            res.error = f"malformed response body ({why}): {self._short_text(r)}"
            return False
        if not contents:
            res.error = "the response has no choices"
            return False
        # An answer that echoes the key gets it masked before anyone parses or records it.
        res.contents = [None if c is None else self._clean(c) for c in contents]
        res.response = scrub(body) if isinstance(body, dict) else None
        return True


def _url_secrets(url: str) -> list[str]:
    """The user-info password/user and the query values of a URL: secrets that it carries."""
    from urllib.parse import parse_qsl, unquote, urlsplit

    try:
        parts = urlsplit(url)
        user, password = parts.username or "", parts.password or ""
        found = [user, password, unquote(user), unquote(password)]
        found += [v for _, v in parse_qsl(parts.query, keep_blank_values=False)]  # decoded values
    except ValueError:
        return []
    if user or password:  # user-info is sent as Basic auth: the header carries it base64-encoded
        found.append(base64.b64encode(f"{unquote(user)}:{unquote(password)}".encode()).decode())
    return [v for v in found if len(v) >= 8]


def _basic_auth(url: str) -> str | None:
    """The ``Authorization`` value of a URL's user-info (``Basic base64(user:password)``); None without."""
    from urllib.parse import unquote, urlsplit

    try:
        parts = urlsplit(url)
        user, password = parts.username, parts.password
    except ValueError:
        return None
    if user is None and password is None:
        return None
    pair = f"{unquote(user or '')}:{unquote(password or '')}".encode()
    return "Basic " + base64.b64encode(pair).decode()


def _without_userinfo(url: str) -> str:
    """``url`` without its user-info (sent as a header instead, by :func:`_basic_auth`)."""
    scheme, sep, rest = url.partition("://")
    host, slash, tail = rest.partition("/")
    return f"{scheme}{sep}{host.rpartition('@')[2]}{slash}{tail}" if "@" in host else url


def _env_proxy(url: str) -> str | None:
    """The proxy the environment names for ``url`` (``HTTPS_PROXY``, ``NO_PROXY``, ...), as httpx read it."""
    from urllib.parse import urlsplit
    from urllib.request import getproxies, proxy_bypass

    try:
        parts = urlsplit(url)
        host = parts.hostname
    except ValueError:
        return None
    proxy = getproxies().get(parts.scheme.lower())
    if proxy is None or (host is not None and proxy_bypass(host)):
        return None
    return proxy


def _http_code(code: Any) -> int | None:
    """The HTTP status an error object's ``code`` names (429, "503"); None for another kind of code."""
    if isinstance(code, str) and code.isdigit() and len(code) == 3:
        code = int(code)
    return code if isinstance(code, int) and not isinstance(code, bool) and 100 <= code <= 599 else None


def _model_entries(r: _Answer | None) -> list[dict[str, Any]] | None:
    """The entries of a ``/models`` answer (``{"data": [{"id": ...}, ...]}``); None when it has none."""
    if r is None or r.status != 200:
        return None
    try:
        data = r.json().get("data")
    except (ValueError, AttributeError, RecursionError):
        return None
    if not isinstance(data, list):
        return None
    found = [m for m in data if isinstance(m, dict) and isinstance(m.get("id"), str)]
    return [{k: v for k, v in m.items() if isinstance(v, str)} for m in found] or None


def _retry_after(r: _Answer) -> float | None:
    value = r.headers.get("retry-after")
    if value is None:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        return None
