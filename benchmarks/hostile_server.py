"""Hostile servers: what a real ``votabench eval --policy openai`` costs against each, and what it records.

A loopback chat-completions server plays one hostile behaviour per case (issue 21, items 1, 3 and 8): a
compression bomb (``gzip, gzip`` as in the issue, a single ``gzip``, an encoding not asked for), an answer
made to be costly to scrub (``a.a.a…`` and one URL, just under the 1 MiB cap), a redirect of every chat
request, a redirecting base URL (the preflight), and a 200 carrying ``{"error": {"code": 429}}``, beside a
healthy server. Each case runs ``votabench eval`` (2 seen episodes, one retry) in a subprocess and reports
its exit status, wall time, peak resident memory (``ru_maxrss`` of that process), how its episodes were
recorded and whether the run is ``complete``, and whether anything printed a traceback. One Markdown table.

    .venv/bin/python benchmarks/hostile_server.py
    .venv/bin/python benchmarks/hostile_server.py --source /path/to/another/checkout --timeout 60

``--source`` runs another checkout's votabench (an older commit, to compare); a case that runs past
``--timeout`` is killed and reported as such.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
ANSWER = "Reasoning: the goal says so.\nAction: done\nObject: none"


def chat_body(content: str) -> bytes:
    choice = {"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}
    return json.dumps({"id": "x", "object": "chat.completion", "model": "m", "choices": [choice]}).encode()


def gzip_of_zeros(n: int) -> bytes:
    """gzip of ``n`` zero bytes, compressed a piece at a time."""
    c = zlib.compressobj(9, zlib.DEFLATED, zlib.MAX_WBITS | 16)
    piece = bytes(1 << 20)
    return b"".join([*(c.compress(piece) for _ in range(n // len(piece))), c.flush()])


@dataclass
class Answer:
    status: int = 200
    body: bytes = b""
    headers: dict[str, str] = field(default_factory=dict)


@dataclass
class Case:
    name: str
    what: str
    chat: Callable[[], Answer]
    models: Answer | None = None  # GET /models (default: one model)


def cases() -> list[Case]:
    bomb2g = gzip_of_zeros(2 << 30)  # ~2 MB, 2 GiB inflated
    stacked = gzip.compress(bomb2g)  # ~3.5 KB on the wire (the answer was 1,942 B)
    bomb512 = gzip_of_zeros(512 << 20)  # ~500 KB, under the cap on the wire
    dots = "a." * 520_000 + " see http://h/v1?key=echoed-secret-123\n" + ANSWER  # ~1 MB, under the cap
    rate = json.dumps({"error": {"code": 429, "message": "rate limited upstream"}}).encode()
    https = {"Location": "https://127.0.0.1:1/v1/chat/completions"}
    return [
        Case("healthy", "a well-formed answer", lambda: Answer(body=chat_body(ANSWER))),
        Case(
            "1 stacked gzip",
            f"Content-Encoding: gzip, gzip; {len(stacked):,} B inflating to 2 GiB",
            lambda: Answer(body=stacked, headers={"Content-Encoding": "gzip, gzip"}),
        ),
        Case(
            "1 gzip bomb",
            f"Content-Encoding: gzip; {len(bomb512):,} B inflating to 512 MiB",
            lambda: Answer(body=bomb512, headers={"Content-Encoding": "gzip"}),
        ),
        Case(
            "1 unknown encoding",
            "Content-Encoding: br (not asked for)",
            lambda: Answer(body=b"\x0b" * 64, headers={"Content-Encoding": "br"}),
        ),
        Case(
            "3 costly to scrub",
            f"'a.a.a…' and one URL, {len(dots.encode()):,} B",
            lambda: Answer(body=chat_body(dots)),
        ),
        Case("8 redirect (chat)", "307 to https:// for each chat request", lambda: Answer(307, b"", https)),
        Case(
            "8 redirect (base URL)",
            "302 for /models: the preflight",
            lambda: Answer(body=chat_body(ANSWER)),
            models=Answer(302, b"", {"Location": "https://127.0.0.1:1/v1/models"}),
        ),
        Case("8 error in a 200", '200 with {"error": {"code": 429, ...}}', lambda: Answer(body=rate)),
    ]


@contextmanager
def serve(case: Case) -> Iterator[str]:
    models = case.models or Answer(body=json.dumps({"data": [{"id": "m", "object": "model"}]}).encode())

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def _send(self, a: Answer) -> None:
            self.send_response(a.status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(a.body)))
            for k, v in a.headers.items():
                self.send_header(k, v)
            self.end_headers()
            self.wfile.write(a.body)

        def do_POST(self) -> None:
            self.rfile.read(int(self.headers.get("Content-Length") or 0))
            self._send(case.chat())

        def do_GET(self) -> None:
            self._send(models)

        def log_message(self, format: str, *args: Any) -> None:
            return None

    class Server(ThreadingHTTPServer):
        def handle_error(self, request: Any, client_address: Any) -> None:
            return None  # a client that abandoned an answer makes the write fail: expected here

    httpd = Server(("127.0.0.1", 0), Handler)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}/v1"
    finally:
        httpd.shutdown()
        httpd.server_close()


def run_case(case: Case, source: Path, tmp: Path, timeout: float) -> dict[str, Any]:
    out = tmp / case.name.replace(" ", "-").replace("(", "").replace(")", "")
    env = dict(os.environ, COLUMNS="200")
    env["PYTHONPATH"] = os.pathsep.join([str(source), str(source / "plugins"), env.get("PYTHONPATH", "")])
    with serve(case) as url:
        cmd = [sys.executable, "-m", "votabench", "eval", "--policy", "openai", "--split", "seen",
               "--limit", "2", "--model", "m", "--base-url", url, "--prompt-mode", "zero-shot",
               "--policy-arg", "max_retries=1", "--policy-arg", "backoff=0.01",
               "--policy-arg", "timeout=600", "--no-progress", "--out", str(out)]  # fmt: skip
        log = tmp / f"{out.name}.log"
        t0 = time.perf_counter()
        with open(log, "wb") as fh:
            proc = subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT, cwd=tmp)
            killer = threading.Timer(timeout, proc.kill)
            killer.start()
            _, status, usage = os.wait4(proc.pid, 0)
            killer.cancel()
        wall = time.perf_counter() - t0
    text = log.read_text(errors="replace")
    rc = os.waitstatus_to_exitcode(status)
    recs = []
    if (out / "episodes.jsonl").exists():
        recs = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines() if x.strip()]
    kinds = Counter(r.get("error_kind") or r.get("end_reason") or "?" for r in recs)
    try:
        complete = json.loads((out / "summary.json").read_text()).get("complete")
    except (OSError, ValueError):
        complete = None
    last = next((x for x in reversed(text.splitlines()) if x.strip()), "")
    return {
        "case": case.name,
        "what": case.what,
        "exit": "killed (timeout)" if rc == -9 else rc,
        "wall_s": round(wall, 1),
        "peak_rss_mb": round(usage.ru_maxrss / 1024),  # KiB on Linux
        "recorded": ", ".join(f"{n} {k}" for k, n in sorted(kinds.items())) or "none",
        "complete": "-" if complete is None else str(complete).lower(),
        "traceback": "Traceback" in text,
        "last_line": last[:140],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, default=REPO, help="the votabench checkout to run")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per case before it is killed")
    ap.add_argument("--json", type=Path, help="also write the rows here")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="hostile-server-") as d:
        rows = [run_case(c, a.source.resolve(), Path(d), a.timeout) for c in cases()]
    cols = ("case", "what", "exit", "wall_s", "peak_rss_mb", "recorded", "complete", "traceback")
    print("| " + " | ".join(cols) + " |")
    print("| --- | --- |" + " ---: |" * 3 + " --- | --- | --- |")
    for r in rows:
        print("| " + " | ".join(str(r[c]) for c in cols) + " |")
    print()
    for r in rows:
        print(f"{r['case']}: {r['last_line']}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))
    raise SystemExit(1 if any(r["traceback"] for r in rows) else 0)


if __name__ == "__main__":
    main()
