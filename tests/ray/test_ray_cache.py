"""Ray actors share the cache of model calls (issue 22.2): a greedy openai eval through two actors, run
twice with ``--cache``, asks a loopback chat server nothing the second time."""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest

ray = pytest.importorskip("ray", reason="the [ray] extra is not installed")
pytest.importorskip("aiohttp", reason="the [openai] extra is not installed")

from typer.testing import CliRunner  # noqa: E402

from votabench.cli.main import app  # noqa: E402

DONE = "Reasoning: finished.\nAction: done\nObject: none"


@pytest.fixture(scope="module")
def chat_url() -> Iterator[tuple[str, list[dict[str, Any]]]]:
    """A chat-completions server on loopback that answers ``done``; the chat requests it got."""
    requests: list[dict[str, Any]] = []

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def _send(self, payload: dict[str, Any]) -> None:
            data = json.dumps(payload).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def do_GET(self) -> None:
            self._send({"data": [{"id": "M", "object": "model"}]})

        def do_POST(self) -> None:
            body = json.loads(self.rfile.read(int(self.headers.get("Content-Length") or 0)))
            requests.append(body)
            message = {"role": "assistant", "content": DONE}
            self._send({"id": "c", "model": "M", "choices": [{"index": 0, "message": message}],
                        "usage": {"prompt_tokens": 7, "completion_tokens": 3}})  # fmt: skip

        def log_message(self, format: str, *args: Any) -> None:
            return None

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}/v1", requests
    finally:
        httpd.shutdown()
        httpd.server_close()


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[None]:
    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    try:
        yield
    finally:
        ray.shutdown()


def test_ray_actors_answer_from_one_cache(ray_cluster, chat_url, tmp_path: Path) -> None:
    url, requests = chat_url
    args = ["eval", "--policy", "openai", "--model", "M", "--base-url", url, "--split", "seen",
            "--limit", "6", "--prompt-mode", "zero-shot", "--no-progress", "--executor", "ray",
            "--ray-workers", "2", "--ray-cpus-per-worker", "0.5",
            "--cache", str(tmp_path / "cache")]  # fmt: skip
    first = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "a")])
    assert first.exit_code == 0, first.output
    assert len(requests) == 6
    again = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "b")])
    assert again.exit_code == 0, again.output
    assert len(requests) == 6  # both actors answered from the cache
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["cache"] == {"hits": 6, "misses": 0, "cached_outputs": 6}
    assert summary["usage"]["total_tokens"] == 60
