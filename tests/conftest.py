"""Test-wide setup: a private VOTABENCH_HOME, and a local copy of the pinned upstream files as the source.

The upstream files are never committed here. They are looked for, in order, in ``$VOTABENCH_SOURCE``
(``$VOTABENCH_TEST_SOURCE`` is an older alias), ``<repo>/../shared/votabench-upstream`` (this project's
workplace and CI), and the download cache that ``votabench data download`` fills (under the user's own
``$VOTABENCH_HOME`` or platform cache folder, read in place). Where none holds every pinned file, every
test is skipped with one reason that says how to get the data. Tests touch no network but loopback.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import NoReturn

import pytest

from votabench.data import load, paths
from votabench.data.sources import source_files

REPO = Path(__file__).resolve().parents[1]
SHARED_COPY = REPO.parent / "shared" / "votabench-upstream"


def _missing(folder: Path) -> list[str]:
    return [f.path for f in source_files() if not (folder / f.path).is_file()]


def find_source() -> tuple[Path | None, str]:
    """The upstream copy the tests read, or None and the reason why there is none.

    A folder named by the environment must be complete: falling back to another copy behind the
    user's back would test other data than the one they pointed at.
    """
    for var in ("VOTABENCH_SOURCE", "VOTABENCH_TEST_SOURCE"):
        env = os.environ.get(var)
        if env:
            folder = Path(env).expanduser().resolve()
            missing = _missing(folder)
            if missing:
                return None, (
                    f"{var}={env} is not a complete copy of the pinned upstream files "
                    f"({len(missing)} of {len(source_files())} missing, e.g. {missing[0]}); "
                    "point it at a complete copy or run `votabench data download`"
                )
            return folder, f"{var}"
    if not _missing(SHARED_COPY):
        return SHARED_COPY.resolve(), "the shared copy beside the checkout"
    cache = paths.upstream_dir()  # the user's own cache: VOTABENCH_HOME is not replaced yet
    if not _missing(cache):
        return cache.resolve(), "the download cache of `votabench data download`"
    return None, (
        "no VoTa-Bench upstream data: set VOTABENCH_SOURCE to a local copy of the pinned files, or run "
        f"`votabench data download` once (fills {cache}); looked in $VOTABENCH_SOURCE, {SHARED_COPY} "
        "and that cache"
    )


UPSTREAM, SOURCE_WHY = find_source()

# Set at import so that subprocesses started by tests (CLI runs) see the same data.
_HOME = Path(tempfile.mkdtemp(prefix="votabench-test-home-"))
os.environ["VOTABENCH_HOME"] = str(_HOME)
if UPSTREAM is not None:
    os.environ["VOTABENCH_SOURCE"] = str(UPSTREAM)
else:
    os.environ.pop("VOTABENCH_SOURCE", None)
# No test may reach the internet: the loader never tries an automatic download unless a test asks for it.
os.environ["VOTABENCH_OFFLINE"] = "1"
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")


def _skip_no_data(*args: object, **kwargs: object) -> NoReturn:
    # One place raises every such skip, so pytest's summary folds them into a single line.
    raise pytest.skip.Exception(SOURCE_WHY, allow_module_level=True)


if UPSTREAM is None:
    # Test modules that load episodes at import (or in parametrize) are skipped, not collection errors.
    load.ensure_built = _skip_no_data  # type: ignore[assignment]


def pytest_report_header(config: pytest.Config) -> str:
    if UPSTREAM is None:
        return f"votabench upstream data: none ({SOURCE_WHY})"
    return f"votabench upstream data: {UPSTREAM} (from {SOURCE_WHY})"


def pytest_runtest_setup(item: pytest.Item) -> None:
    if UPSTREAM is None:
        _skip_no_data()


@pytest.fixture(scope="session")
def upstream_dir() -> Path:
    """The offline copy of the pinned upstream files (read-only)."""
    assert UPSTREAM is not None
    return UPSTREAM


@pytest.fixture(scope="session")
def votabench_home() -> Path:
    return _HOME


@pytest.fixture
def fake_hub():
    """A loopback stand-in for the model hub: 404 to everything, recording each path asked for (tests
    that a mistyped model name never reaches the network)."""
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    hits: list[str] = []

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            hits.append(self.path)
            self.send_response(404)
            self.send_header("Content-Length", "0")
            self.end_headers()

        do_HEAD = do_GET

        def log_message(self, *args: object) -> None:
            return None

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}", hits
    server.shutdown()
    server.server_close()
