"""Fixtures of the policy tests: tiny checkpoints (built from configs) and a scripted chat server.

The server is a real ``ThreadingHTTPServer`` on 127.0.0.1 speaking the chat-completions API, so the
OpenAI policy is exercised over real sockets: status codes, slow answers, dropped connections.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest


@pytest.fixture(scope="session")
def tiny_text_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from votabench_hf.tiny import build_tiny_text_model

    return build_tiny_text_model(tmp_path_factory.mktemp("tiny-text"))


@pytest.fixture(scope="session")
def tiny_vlm_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from votabench_hf.tiny import build_tiny_vlm

    return build_tiny_vlm(tmp_path_factory.mktemp("tiny-vlm"))


# ------------------------------------------------------------------------------------------------
# A real chat-completions server on loopback, scripted per request.


@dataclass
class Reply:
    """What the server does with one request."""

    content: str | None = "Action: done\nObject: none"
    status: int = 200
    delay: float = 0.0  # seconds before answering
    drop: bool = False  # close the connection without answering
    malformed: bool = False  # a 200 whose body is not JSON
    retry_after: float | None = None
    n: int | None = None  # choices to return (default: the request's n, or 1)
    trickle: float = 0.0  # seconds between the bytes of the body (a server that trickles its answer)
    chunked: bool = False  # no Content-Length: the body comes in chunks (the client learns its size late)
    echo_auth: bool = False  # the answer (or the error body) quotes the request's Authorization header
    body: bytes | None = None  # sent as it is instead of the scripted answer (with the status above)
    headers: dict[str, str] = field(default_factory=dict)  # more headers (Location, Content-Encoding)


@dataclass
class ChatServer:
    """``responder(body, index) -> Reply`` decides each answer; requests and concurrency are recorded."""

    responder: Callable[[dict[str, Any], int], Reply]
    requests: list[dict[str, Any]] = field(default_factory=list)
    headers: list[dict[str, str]] = field(default_factory=list)
    paths: list[str] = field(default_factory=list)  # each request's path, query included
    in_flight: int = 0
    max_in_flight: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)
    url: str = ""
    # GET /models: the models listed, or (models_status other than 200) that status with models_headers.
    models: list[dict[str, Any]] = field(default_factory=lambda: [{"id": "served-model", "object": "model"}])
    models_status: int = 200
    models_headers: dict[str, str] = field(default_factory=dict)

    def handle(self, handler: BaseHTTPRequestHandler) -> None:
        length = int(handler.headers.get("Content-Length") or 0)
        body = json.loads(handler.rfile.read(length) or b"{}")
        with self.lock:
            index = len(self.requests)
            self.requests.append(body)
            self.headers.append(dict(handler.headers))
            self.paths.append(handler.path)
            self.in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self.in_flight)
        try:
            reply = self.responder(body, index)
            if reply.delay:
                time.sleep(reply.delay)
            if reply.drop:
                handler.close_connection = True
                handler.connection.shutdown(2)  # the client sees the connection vanish mid-request
                return
            auth = handler.headers.get("Authorization", "")
            if reply.body is not None:
                payload = reply.body
            elif reply.malformed:
                payload = b"<html>not json</html>"
            elif reply.status != 200:
                why = f"scripted {reply.status}" + (
                    f"; you sent Authorization: {auth}" if reply.echo_auth else ""
                )
                payload = json.dumps({"error": {"message": why}}).encode()
            else:
                n = reply.n or int(body.get("n") or 1)
                content = reply.content
                if reply.echo_auth:
                    content = f"{content or ''}\nI was called with Authorization: {auth}"
                message = {"role": "assistant", "content": content}
                choices = [{"index": i, "message": message, "finish_reason": "stop"} for i in range(n)]
                payload = json.dumps(
                    {"id": f"cmpl-{index}", "object": "chat.completion", "model": body.get("model"),
                     "choices": choices, "usage": {"prompt_tokens": 10, "completion_tokens": 5}}
                ).encode()  # fmt: skip
            handler.send_response(reply.status)
            handler.send_header("Content-Type", "application/json")
            if reply.chunked:
                handler.send_header("Transfer-Encoding", "chunked")
            else:
                handler.send_header("Content-Length", str(len(payload)))
            if reply.retry_after is not None:
                handler.send_header("Retry-After", str(reply.retry_after))
            for name, value in reply.headers.items():
                handler.send_header(name, value)
            handler.end_headers()
            if reply.chunked:
                for i in range(0, len(payload), 1 << 16):
                    part = payload[i : i + (1 << 16)]
                    handler.wfile.write(b"%x\r\n%s\r\n" % (len(part), part))
                handler.wfile.write(b"0\r\n\r\n")
            elif reply.trickle:
                for i in range(len(payload)):
                    handler.wfile.write(payload[i : i + 1])
                    handler.wfile.flush()
                    time.sleep(reply.trickle)
            else:
                handler.wfile.write(payload)
        finally:
            with self.lock:
                self.in_flight -= 1


def _serve(server: ChatServer) -> Iterator[ChatServer]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def do_POST(self) -> None:
            if self.path.split("?")[0].rstrip("/").endswith("/chat/completions"):
                server.handle(self)
            else:
                self.send_error(404)

        def do_GET(self) -> None:
            if self.path.split("?")[0].rstrip("/").endswith("/models"):
                ok = server.models_status == 200
                payload = json.dumps({"data": server.models} if ok else {"error": "scripted"}).encode()
                self.send_response(server.models_status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                for name, value in server.models_headers.items():
                    self.send_header(name, value)
                self.end_headers()
                self.wfile.write(payload)
            else:
                self.send_error(404)

        def log_message(self, format: str, *args: Any) -> None:
            return None

    class Server(ThreadingHTTPServer):
        request_queue_size = 128  # the default backlog (5) drops bursts of connects, unlike real servers

        def handle_error(self, request: Any, client_address: Any) -> None:
            return None  # clients that gave up (timeouts) make writes fail; that is the point of those tests

    httpd = Server(("127.0.0.1", 0), Handler)
    httpd.daemon_threads = True
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    server.url = f"http://127.0.0.1:{httpd.server_address[1]}/v1"
    try:
        yield server
    finally:
        httpd.shutdown()
        httpd.server_close()


@pytest.fixture
def chat_server() -> Iterator[Callable[[Callable[[dict[str, Any], int], Reply]], ChatServer]]:
    """Start servers with ``chat_server(responder)``; all are shut down after the test."""
    started: list[Iterator[ChatServer]] = []

    def start(responder: Callable[[dict[str, Any], int], Reply]) -> ChatServer:
        gen = _serve(ChatServer(responder))
        started.append(gen)
        return next(gen)

    yield start
    for gen in started:
        next(gen, None)


@pytest.fixture
def reply_cls() -> type[Reply]:
    return Reply


FIXED_ANSWER = "Reasoning: the apple comes first.\nAction: find\nObject: apple"


@pytest.fixture(scope="session")
def fixed_vlm_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny VLM whose greedy answer is always ``FIXED_ANSWER`` (well-formed, for end-to-end runs)."""
    from votabench_hf.tiny import build_tiny_vlm

    return build_tiny_vlm(tmp_path_factory.mktemp("fixed-vlm"), answer=FIXED_ANSWER)


@pytest.fixture(scope="session")
def fixed_answer() -> str:
    return FIXED_ANSWER
