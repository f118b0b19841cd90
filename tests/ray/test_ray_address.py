"""A wrong ``--ray-address`` fails in seconds with one line and leaves no run folder (issue 21.11).

Ray itself retries an address that does not answer for many minutes. The addresses here are real
loopback sockets: a port nothing listens on, a server that accepts and never answers, and one that
answers but is not Ray (an HTTP/1 server). A live cluster passing the check is in
test_ray_executor.py (it needs the module's Ray).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="the [ray] extra is not installed")

from votabench.runner.config import RunError
from votabench.runner.ray_executor import check_ray_address


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port  # closed again: nothing listens there


@pytest.fixture
def server(request: pytest.FixtureRequest) -> Iterator[str]:
    """``host:port`` of a loopback server that, per the parameter, never answers or answers HTTP/1."""
    answer: bytes | None = request.param
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen()
    held: list[socket.socket] = []
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            try:
                conn, _ = sock.accept()
            except OSError:
                return
            held.append(conn)
            if answer is not None:
                conn.recv(1024)
                conn.sendall(answer)
                conn.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        yield f"127.0.0.1:{sock.getsockname()[1]}"
    finally:
        stop.set()
        sock.close()
        for c in held:
            c.close()


HTTP1 = b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    # The bound is generous (start-up of a loaded machine); Ray's own retries would take minutes.
    return subprocess.run(
        [sys.executable, "-m", "votabench", *args], capture_output=True, text=True, env=env, timeout=120
    )


def _assert_one_line_no_folder(p: subprocess.CompletedProcess[str], out: Path, why: str) -> None:
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: cannot reach the Ray cluster"), p.stderr
    assert why in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("scheme", ["", "ray://"])
def test_eval_with_an_address_nothing_listens_on(tmp_path: Path, scheme: str) -> None:
    out = tmp_path / "run"
    address = f"{scheme}127.0.0.1:{_free_port()}"
    p = _cli("eval", "--policy", "expert", "--limit", "2", "--executor", "ray", "--ray-address", address,
             "--out", str(out), "--no-progress")  # fmt: skip
    _assert_one_line_no_folder(p, out, "connection refused")


@pytest.mark.parametrize("server", [HTTP1], indirect=True, ids=["http1"])
def test_eval_with_an_address_that_is_not_ray(tmp_path: Path, server: str) -> None:
    out = tmp_path / "run"
    p = _cli("eval", "--policy", "expert", "--limit", "2", "--executor", "ray", "--ray-address", server,
             "--out", str(out), "--no-progress")  # fmt: skip
    _assert_one_line_no_folder(p, out, "not Ray")


def test_collect_with_an_address_nothing_listens_on(tmp_path: Path) -> None:
    out = tmp_path / "data"
    address = f"127.0.0.1:{_free_port()}"
    p = _cli("collect", "--policy", "noisy-expert", "--judge", "oracle", "--split", "train", "--limit", "2",
             "--executor", "ray", "--ray-address", address, "--out", str(out))  # fmt: skip
    _assert_one_line_no_folder(p, out, "connection refused")


@pytest.mark.parametrize("server", [None], indirect=True, ids=["silent"])
def test_a_server_that_never_answers_fails_after_the_probe_timeout(server: str) -> None:
    with pytest.raises(RunError, match=r"no answer within 0\.5 s"):
        check_ray_address(server, timeout=0.5)


def test_ray_address_in_the_environment_is_checked_too(monkeypatch: pytest.MonkeyPatch) -> None:
    # ray.init joins $RAY_ADDRESS even when no address is given: so is it checked.
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{_free_port()}")
    with pytest.raises(RunError, match="connection refused"):
        check_ray_address(None)


@pytest.mark.parametrize("bad", ["localhost", "localhost:port", "nosuchhost.invalid:6379"])
def test_addresses_that_name_no_host_and_port(bad: str) -> None:
    with pytest.raises(RunError, match="cannot reach the Ray cluster") as e:
        check_ray_address(bad, timeout=2)
    assert "--" not in str(e.value)  # the Python API's error names no command-line flag
