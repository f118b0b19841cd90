"""How much the model policies gain from serving all lanes of a runner step at once.

Part 1, ``openai``: one ``act`` over N lanes against a loopback chat-completions server that answers each
request after a fixed latency (standing in for a model server), at several ``concurrency`` settings.
Part 2, ``hf``: one ``act`` over N lanes with the tiny VLM and images, batched (one ``generate``) versus
one lane per call. Part 3: ``parse_response`` throughput. Ratios are measured side by side in one run.

    python benchmarks/bench_models.py --lanes 32 --latency 0.05 --repeat 3
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

ANSWER = "Reasoning: the apple comes first.\nAction: find\nObject: apple"


def _server(latency: float) -> tuple[ThreadingHTTPServer, str]:
    body = json.dumps({"choices": [{"message": {"role": "assistant", "content": ANSWER}}]}).encode()

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def do_POST(self) -> None:
            self.rfile.read(int(self.headers.get("Content-Length") or 0))
            time.sleep(latency)
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: Any) -> None:
            return None

    class Server(ThreadingHTTPServer):
        request_queue_size = 256
        daemon_threads = True

    httpd = Server(("127.0.0.1", 0), Handler)
    threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    return httpd, f"http://127.0.0.1:{httpd.server_address[1]}/v1"


def _inputs(n: int, image: bool) -> list[Any]:
    from PIL import Image

    from votabench.backends.base import Observation
    from votabench.data import load_episodes
    from votabench.policies.base import AgentInput

    eps = load_episodes("seen")[:n]
    out = []
    for i, ep in enumerate(eps):
        img = Image.new("RGB", (448, 448), (5 * i % 255, 90, 160)) if image else None
        obs = Observation(ep.instruction, "", ("apple", "fridge", "microwave"), 0, image=img)
        out.append(AgentInput(lane=i, episode=ep, observation=obs, history=[]))
    return out


def _median_time(fn: Any, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_openai(lanes: int, latency: float, repeat: int) -> None:
    from votabench_openai.policy import OpenAIPolicy

    httpd, url = _server(latency)
    inputs = _inputs(lanes, image=True)
    rows = []
    for conc in (1, 4, 8, lanes):
        policy = OpenAIPolicy(model="m", base_url=url, concurrency=conc, prompt_mode="zero-shot")
        try:
            policy.act(inputs[:2])  # warm the connection pool and the loop thread
            t = _median_time(lambda p=policy: p.act(inputs), repeat)
            rows.append((conc, t, policy.client.max_in_flight))
        finally:
            policy.close()
    httpd.shutdown()
    base = rows[0][1]
    print(
        f"\nopenai: one act() over {lanes} lanes with images, server latency {latency * 1000:.0f} ms/request"
    )
    print(f"median of {repeat}")
    print(f"{'concurrency':>11} {'s / step':>9} {'requests/s':>11} {'max in flight':>14} {'speedup':>8}")
    for conc, t, peak in rows:
        print(f"{conc:>11} {t:>9.3f} {lanes / t:>11.1f} {peak:>14} {base / t:>7.1f}x")


def bench_hf(lanes: int, repeat: int, max_tokens: int) -> None:
    from votabench_hf.policy import HFPolicy
    from votabench_hf.tiny import build_tiny_vlm

    inputs = _inputs(lanes, image=True)
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for label, answer, tokens in (
            ("fixed answer (1 new token)", ANSWER, 8),
            ("random weights", None, max_tokens),
        ):
            path = build_tiny_vlm(Path(tmp) / label.split()[0], answer=answer)
            policy = HFPolicy(model=str(path), prompt_mode="sft", max_tokens=tokens, parse_retries=0)
            policy.act(inputs[:2])  # warm-up
            batched = _median_time(lambda p=policy: p.act(inputs), repeat)
            one_by_one = _median_time(lambda p=policy: [p.act([x]) for x in inputs], repeat)
            rows.append((label, tokens, batched, one_by_one))
    print(f"\nhf: tiny Qwen2-VL (0.21 M parameters) on CPU, {lanes} lanes with 448x448 images, sft prompts")
    print(f"median of {repeat}")
    print(f"{'model':<28} {'max new':>7} {'batched s':>10} {'1-by-1 s':>9} {'speedup':>8}")
    for label, tokens, b, o in rows:
        print(f"{label:<28} {tokens:>7} {b:>10.3f} {o:>9.3f} {o / b:>7.1f}x")


def bench_parse(n: int) -> None:
    from votabench.policies.parsing import parse_response

    texts = [ANSWER, "Action: [pick up]\nObject: [Apple]", "Action: grab\nObject: spaceship", "", "x" * 2000]
    objs = ["apple", "fridge", "microwave", "counter top"]
    t0 = time.perf_counter()
    for i in range(n):
        parse_response(texts[i % len(texts)], objs)
    dt = time.perf_counter() - t0
    print(f"\nparse_response: {n / dt:,.0f} answers/s ({dt / n * 1e6:.1f} us each, mixed answers)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=32)
    ap.add_argument("--latency", type=float, default=0.05, help="server seconds per request")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--hf-lanes", type=int, default=16)
    ap.add_argument("--max-tokens", type=int, default=16, help="new tokens of the random-weights model")
    args = ap.parse_args()
    bench_openai(args.lanes, args.latency, args.repeat)
    bench_hf(args.hf_lanes, args.repeat, args.max_tokens)
    bench_parse(20000)


if __name__ == "__main__":
    main()
