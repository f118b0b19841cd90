"""How far the OpenAI-compatible client is from the transport floor: three ways, one run, as ratios.

Against an instant chat-completions server (aiohttp, in its own process, answering every request at
once with one valid step), for each concurrency (1 / 8 / 32) and observation (text / image):

* ``eval``: ``votabench eval --policy openai`` as the runner runs it (lanes = concurrency), on the
  first ``--episodes`` seen episodes; the server keeps the request bodies of this run;
* ``client``: a bare loop of the project's :class:`ChatClient` sending those very bodies;
* ``floor``: a bare ``aiohttp`` loop sending the same bodies (one session, ``concurrency`` in flight).

Image runs send PNG (lossless, the default); ``--jpeg`` adds runs with ``image_format=JPEG``.

The three modes alternate within each round (``--repeat`` rounds; min and median), so a load change
on the machine hits them alike; the table gives, per mode, the wall time, the CPU time of this process
(all its threads; the server runs in another) and each over the floor's. On a loaded machine the CPU
ratio is the one that holds (a starved process waits for the scheduler at every thread hand-off, and
``eval`` has one per runner step); requests per CPU-second are requests per core.

    nice -n 10 python benchmarks/bench_transport.py --episodes 100 --image-episodes 40 --repeat 3
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

ANSWER = "Reasoning: the apple comes first.\nAction: find\nObject: apple"


# ---------------------------------------------------------------------------------------- the server
def serve(port_file: str) -> None:
    """An instant server: POST /v1/chat/completions answers ANSWER (keeping the bodies while recording),
    GET /v1/models names model ``m``; /record/on, /record/off and /bodies steer the recording."""
    from aiohttp import web

    body = json.dumps(
        {"choices": [{"message": {"role": "assistant", "content": ANSWER}, "finish_reason": "stop"}]}
    ).encode()
    state: dict[str, Any] = {"record": False, "bodies": []}

    async def chat(request: web.Request) -> web.Response:
        raw = await request.read()
        if state["record"]:
            state["bodies"].append(raw)
        return web.Response(body=body, content_type="application/json")

    async def models(request: web.Request) -> web.Response:
        return web.json_response({"data": [{"id": "m", "object": "model"}]})

    async def record(request: web.Request) -> web.Response:
        state["record"] = request.match_info["what"] == "on"
        if state["record"]:
            state["bodies"] = []
        return web.Response(text="ok")

    async def bodies(request: web.Request) -> web.Response:
        return web.Response(body=b"[" + b",".join(state["bodies"]) + b"]", content_type="application/json")

    app = web.Application(client_max_size=64 << 20)
    app.router.add_post("/v1/chat/completions", chat)
    app.router.add_get("/v1/models", models)
    app.router.add_get("/record/{what}", record)
    app.router.add_get("/bodies", bodies)

    async def main() -> None:
        runner = web.AppRunner(app, access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, "127.0.0.1", 0, backlog=512)
        await site.start()
        port = site._server.sockets[0].getsockname()[1]  # type: ignore[union-attr]
        Path(port_file).write_text(str(port))
        await asyncio.Event().wait()

    asyncio.run(main())


def start_server() -> tuple[subprocess.Popen[bytes], str]:
    port_file = tempfile.mktemp()
    proc = subprocess.Popen([sys.executable, __file__, "--serve", port_file])
    for _ in range(200):
        if os.path.exists(port_file) and Path(port_file).read_text():
            break
        time.sleep(0.05)
    port = Path(port_file).read_text()
    os.unlink(port_file)
    return proc, f"http://127.0.0.1:{port}"


def _get(url: str) -> bytes:
    with urllib.request.urlopen(url) as r:
        data: bytes = r.read()
        return data


# ---------------------------------------------------------------------------------------- the modes
def run_eval(root: str, url: str, n_episodes: int, conc: int, observation: str, out: Path) -> int:
    """``observation``: text, image (PNG, the default encoding) or image/jpeg."""
    from votabench.runner import RunConfig, Runner

    args: dict[str, Any] = {"base_url": f"{url}/v1", "model": "m", "concurrency": conc}
    if observation == "image/jpeg":
        observation, args["image_format"] = "image", "JPEG"
    cfg = RunConfig(policy="openai", policy_args=args, limit=n_episodes, lanes=conc, observation=observation)
    r = Runner(cfg, out, progress=False)
    r.run()
    return sum(x.n_outputs for x in r.records)


def run_client(url: str, bodies: list[dict[str, Any]], conc: int) -> None:
    from votabench_openai.client import ChatClient

    client = ChatClient(f"{url}/v1", "m", concurrency=conc)
    try:
        params = [{k: v for k, v in b.items() if k not in ("model", "messages")} for b in bodies]
        results = client.run([client.chat(b["messages"], **p) for b, p in zip(bodies, params, strict=True)])
        assert all(r.error is None for r in results), results[0].error
    finally:
        client.close()


def run_floor(url: str, raw: list[bytes], conc: int) -> None:
    import aiohttp

    async def main() -> None:
        sem = asyncio.Semaphore(conc)
        headers = {"Content-Type": "application/json"}
        async with aiohttp.ClientSession(connector=aiohttp.TCPConnector(limit=conc)) as s:

            async def one(data: bytes) -> None:
                async with sem, s.post(f"{url}/v1/chat/completions", data=data, headers=headers) as r:
                    json.loads(await r.read())

            await asyncio.gather(*(one(d) for d in raw))

    asyncio.run(main())


def bench(url: str, observation: str, n_episodes: int, concs: list[int], repeat: int) -> list[str]:
    rows = []
    for conc in concs:
        times: dict[str, list[float]] = {"eval": [], "client": [], "floor": []}
        cpus: dict[str, list[float]] = {"eval": [], "client": [], "floor": []}
        n_requests = 0
        bodies: list[dict[str, Any]] = []
        raw: list[bytes] = []
        with tempfile.TemporaryDirectory() as tmp:
            for rnd in range(repeat):
                _get(f"{url}/record/{'on' if rnd == 0 else 'off'}")
                t0, c0 = time.perf_counter(), time.process_time()
                run_eval(tmp, url, n_episodes, conc, observation, Path(tmp) / f"r{rnd}")
                times["eval"].append(time.perf_counter() - t0)
                cpus["eval"].append(time.process_time() - c0)
                if rnd == 0:
                    _get(f"{url}/record/off")
                    bodies = json.loads(_get(f"{url}/bodies"))
                    raw = [json.dumps(b).encode() for b in bodies]
                    n_requests = len(bodies)
                order = ("client", "floor") if rnd % 2 == 0 else ("floor", "client")
                for mode in order:
                    t0, c0 = time.perf_counter(), time.process_time()
                    run_client(url, bodies, conc) if mode == "client" else run_floor(url, raw, conc)
                    times[mode].append(time.perf_counter() - t0)
                    cpus[mode].append(time.process_time() - c0)
        floor_min, floor_cpu = min(times["floor"]), min(cpus["floor"])
        cells = []
        for mode in ("eval", "client", "floor"):
            lo, med, cpu = min(times[mode]), statistics.median(times[mode]), min(cpus[mode])
            cells.append(
                f"{lo:6.2f}/{med:6.2f} s {lo / floor_min:5.2f}x | cpu {cpu:5.2f} s "
                f"{n_requests / cpu:6.0f}/cpu-s {cpu / floor_cpu:5.2f}x"
            )
        rows.append(f"{observation:<10} {conc:>4} {n_requests:>6}  " + "  ".join(cells))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--serve", help=argparse.SUPPRESS)
    ap.add_argument("--episodes", type=int, default=100, help="seen episodes of the text runs")
    ap.add_argument("--image-episodes", type=int, default=40, help="image-run episodes (0: none)")
    ap.add_argument("--concurrency", default="1,8,32")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--jpeg", action="store_true", help="also the image runs with image_format=JPEG (lossy)")
    args = ap.parse_args()
    if args.serve:
        serve(args.serve)
        return
    concs = [int(c) for c in args.concurrency.split(",")]
    proc, url = start_server()
    try:
        print(f"load average at start: {os.getloadavg()[0]:.2f}; {args.repeat} alternated rounds, min/median")
        head = (
            "each mode: wall min/median s, wall min over the floor's | CPU s (min), requests per "
            "CPU-second, CPU over the floor's"
        )
        w = 58
        names = f"{'obs':<10} {'conc':>4} {'reqs':>6}  {'eval':^{w}}  {'client':^{w}}"
        print(f"{names}  {'floor (aiohttp)':^{w}}")
        print(f"({head})")
        runs = [("text", args.episodes), ("image", args.image_episodes)]
        if args.jpeg:
            runs.append(("image/jpeg", args.image_episodes))
        for observation, n in runs:
            if n:
                for row in bench(url, observation, n, concs, args.repeat):
                    print(row, flush=True)
        print(f"load average at end: {os.getloadavg()[0]:.2f}")
    finally:
        proc.terminate()
        proc.wait()


if __name__ == "__main__":
    main()
