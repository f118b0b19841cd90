"""The console examples of docs/ still print what the docs show.

Every fenced block preceded by ``<!-- docs-test ... -->`` is run: each ``$ command`` line (``\\`` continues
it) through bash, its stdout and stderr together compared with the lines shown under it, and a
``[exit N]`` line with its exit status (0 when none is shown). Timings, clock times and dates are masked;
a line ``...`` stands for any number of lines. The marker's options say how to run the block:

* ``columns=N``: the terminal width the output was rendered at (default 80, rich's width for a pipe);
* ``cwd=repo``: run in the repository root (read-only commands on committed files) instead of an empty
  folder;
* ``home=fresh:PATH``: an empty ``VOTABENCH_HOME`` and no ``VOTABENCH_SOURCE`` (the doc shows it as PATH);
* ``mirror=HOST:PORT``: a loopback HTTP server on a free port serves the upstream copy where the doc
  shows HOST:PORT.

Only cheap commands are marked (the whole file runs in well under a minute).
"""

from __future__ import annotations

import functools
import os
import re
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs"
MARKER = re.compile(r"^<!-- docs-test(?P<opts>[^>]*?)-->\n+```[a-z]*\n(?P<body>.*?)^```", re.M | re.S)
MASKS = (  # in this order: a date holds a clock time
    (re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(?:\.\d+)?(?:[+-]\d\d:\d\d|Z)?"), "<DATE>"),
    (re.compile(r"\b\d+\.\d+ s\b"), "<T> s"),  # "in 1.1 s", "(40/40 episodes, 0.1 s)"
    (re.compile(r"-?\d+:\d\d:\d\d|-:--:--"), "<H:MM:SS>"),  # progress-bar clocks
)


@dataclass
class Command:
    text: str
    expected: list[str] = field(default_factory=list)
    exit_code: int = 0


@dataclass
class Example:
    doc: str
    line: int
    opts: dict[str, str]
    commands: list[Command]

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}"


def _parse(body: str) -> list[Command]:
    commands: list[Command] = []
    lines = body.splitlines()
    i = 0
    while i < len(lines):
        ln = lines[i]
        if ln.startswith("$ "):
            text = ln[2:]
            while text.endswith("\\") and i + 1 < len(lines):
                i += 1
                text = text[:-1] + " " + lines[i].strip()
            commands.append(Command(text))
        elif commands:
            m = re.fullmatch(r"\[exit (\d+)\]", ln.strip())
            if m:
                commands[-1].exit_code = int(m.group(1))
            else:
                commands[-1].expected.append(ln)
        i += 1
    for c in commands:
        while c.expected and not c.expected[-1].strip():
            c.expected.pop()
    return commands


def examples() -> list[Example]:
    out = []
    for doc in sorted(DOCS.glob("*.md")):
        text = doc.read_text()
        for m in MARKER.finditer(text):
            opts = dict(o.split("=", 1) for o in m.group("opts").split())
            line = text[: m.start()].count("\n") + 1
            out.append(Example(doc.name, line, opts, _parse(m.group("body"))))
    return out


EXAMPLES = examples()


def _normalise(lines: list[str]) -> list[str]:
    out = []
    for ln in lines:
        for pattern, repl in MASKS:
            ln = pattern.sub(repl, ln)
        out.append(ln.rstrip())
    while out and not out[-1]:
        out.pop()
    return out


def _matches(expected: list[str], actual: list[str]) -> bool:
    """``expected`` equals ``actual`` where each ``...`` line may stand for any lines."""
    parts: list[list[str]] = [[]]
    for ln in expected:
        if ln.strip() in ("...", "…"):
            parts.append([])
        else:
            parts[-1].append(ln)
    if len(parts) == 1:
        return expected == actual
    first, *middle, last = parts
    if actual[: len(first)] != first or (last and actual[-len(last) :] != last):
        return False
    pos, end = len(first), len(actual) - len(last)
    for part in middle:
        for start in range(pos, end - len(part) + 1):
            if actual[start : start + len(part)] == part:
                pos = start + len(part)
                break
        else:
            return False
    return pos <= end


def _shim(tmp: Path) -> str:
    """A ``votabench`` on PATH that runs this interpreter (and so this checkout, via PYTHONPATH)."""
    bin_dir = tmp / "bin"
    bin_dir.mkdir()
    exe = bin_dir / "votabench"
    exe.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m votabench "$@"\n')
    exe.chmod(0o755)
    return str(bin_dir)


@pytest.fixture
def mirror(upstream_dir: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """The upstream copy served on 127.0.0.1 (``python -m http.server``, as the docs' demo used)."""

    class Quiet(SimpleHTTPRequestHandler):
        def log_message(self, *args: object) -> None:
            pass

    for var in ("http_proxy", "HTTP_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(upstream_dir)))
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield f"127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


def test_examples_are_found() -> None:
    assert len(EXAMPLES) >= 4, [e.id for e in EXAMPLES]
    assert all(e.commands for e in EXAMPLES)


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda e: e.id)
def test_example(example: Example, tmp_path: Path, request: pytest.FixtureRequest) -> None:
    opts = example.opts
    doc_host = opts.get("mirror")
    host = request.getfixturevalue("mirror") if doc_host else None  # before env: it clears proxies
    env = dict(os.environ, COLUMNS=opts.get("columns", "80"), LINES="50", TERM="dumb")
    env.pop("FORCE_COLOR", None)
    env["PATH"] = _shim(tmp_path) + os.pathsep + env["PATH"]
    subst: list[tuple[str, str]] = []  # (what this run printed, what the doc shows)
    if "home" in opts:
        kind, _, shown = opts["home"].partition(":")
        assert kind == "fresh", opts
        home = tmp_path / "home"
        env["VOTABENCH_HOME"] = str(home)
        env.pop("VOTABENCH_SOURCE", None)
        subst.append((str(home), shown))
    cwd = REPO if opts.get("cwd") == "repo" else tmp_path
    for cmd in example.commands:
        text = cmd.text.replace(doc_host, host) if doc_host and host else cmd.text
        r = subprocess.run(
            ["bash", "-c", text],
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            timeout=180,
        )
        out = r.stdout
        if doc_host and host:
            out = out.replace(host, doc_host)
        for mine, shown in subst:
            out = out.replace(mine, shown)
        actual, expected = _normalise(out.splitlines()), _normalise(cmd.expected)
        where = f"{example.id}: $ {cmd.text}"
        assert r.returncode == cmd.exit_code, (
            f"{where}: exit {r.returncode}, the doc shows {cmd.exit_code}\n{out}"
        )
        assert _matches(expected, actual), f"{where}: output differs from the doc\n" + "\n".join(
            _diff(expected, actual)
        )


def _diff(expected: list[str], actual: list[str]) -> Iterator[str]:
    import difflib

    yield from difflib.unified_diff(expected, actual, "doc", "actual", lineterm="")


def test_the_matcher() -> None:
    assert _matches(["a", "...", "d"], ["a", "b", "c", "d"])
    assert _matches(["a", "...", "c", "...", "e"], ["a", "b", "c", "d", "e"])
    assert not _matches(["a", "...", "d"], ["a", "b", "c"])
    assert not _matches(["a", "b"], ["a", "b", "c"])
    assert _normalise(["run in 1.1 s", "bar 0:00:01", "built 2026-12-13T01:04:06+00:00  "]) == [
        "run in <T> s",
        "bar <H:MM:SS>",
        "built <DATE>",
    ]
