"""Results on stdout, everything else on stderr, for eval, collect, report and fidelity.

A user pipes stdout into a file or another tool: it must hold the results table only. Progress bars,
hints ("run written to", "--resume"), counts and warnings go to stderr, and the bar's last frame never
shares a line with the table, whether stderr is a pipe, the same pipe, or a terminal.
"""

from __future__ import annotations

import os
import pty
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

BAR = "━"  # rich's progress bar glyph (heavy table borders use it too)
BAR_LINE = re.compile(r"\b(eval|collect|fidelity)\b\W*━")  # a progress bar's frame


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "votabench", *args]


def _env() -> dict[str, str]:
    return dict(os.environ, COLUMNS="100")


def _split(*args: str) -> tuple[str, str]:
    r = subprocess.run(_cmd(*args), capture_output=True, text=True, timeout=300, env=_env())
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout, r.stderr


def _merged(*args: str) -> str:
    r = subprocess.run(
        _cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300, env=_env()
    )
    assert r.returncode == 0, r.stdout
    return r.stdout


def _stderr_on_a_terminal(*args: str) -> tuple[str, str]:
    """stdout a pipe, stderr a terminal (``votabench eval ... | tee log``): the bar is live."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(_cmd(*args), stdout=subprocess.PIPE, stderr=slave, env=_env())
    os.close(slave)
    chunks: list[bytes] = []

    def drain() -> None:
        while True:
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO: the child closed the terminal
                return
            if not data:
                return
            chunks.append(data)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    out, _ = proc.communicate(timeout=300)
    reader.join(timeout=10)
    os.close(master)
    assert proc.returncode == 0, out
    return out.decode(), b"".join(chunks).decode(errors="replace")


def _table_only(stdout: str, first: str, last: str) -> None:
    lines = [ln for ln in stdout.splitlines() if ln.strip()]
    assert first in lines[0], stdout
    assert last in lines[-1], stdout
    assert not BAR_LINE.search(stdout) and "\x1b" not in stdout, stdout


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("streams") / "run"
    _split("eval", "--policy", "expert", "--limit", "3", "--out", str(out), "--no-progress")
    return out


def test_eval(tmp_path: Path) -> None:
    args = ["eval", "--policy", "expert", "--limit", "3"]
    out, err = _split(*args, "--out", str(tmp_path / "a"))
    _table_only(out, "expert on seen (3/3 episodes", "Overall")
    assert "3/3 episodes succeeded" in err and "run written to" in err and BAR_LINE.search(err)

    merged = _merged(*args, "--out", str(tmp_path / "b"))
    title = next(ln for ln in merged.splitlines() if "expert on seen" in ln)
    assert title.strip().startswith("expert on seen")  # the bar's last frame ended its line first

    out, term = _stderr_on_a_terminal(*args, "--out", str(tmp_path / "c"))
    _table_only(out, "expert on seen (3/3 episodes", "Overall")
    assert BAR in term and "run written to" in term


def test_collect(tmp_path: Path) -> None:
    out, err = _split("collect", "--limit", "2", "--out", str(tmp_path / "a"))
    _table_only(out, "tree-search collection", "└")
    assert BAR_LINE.search(err) and "LLaMA-Factory files" in err

    merged = _merged("collect", "--limit", "2", "--out", str(tmp_path / "b"))
    title = next(ln for ln in merged.splitlines() if "tree-search collection" in ln)
    assert title.strip().startswith("tree-search collection")

    out, term = _stderr_on_a_terminal("collect", "--limit", "2", "--out", str(tmp_path / "c"))
    _table_only(out, "tree-search collection", "└")
    assert BAR in term


def test_report(run_dir: Path) -> None:
    out, err = _split("report", str(run_dir), "--no-plots", "--trajectories", "1")
    _table_only(out, "expert: 3 episodes", "Overall")
    assert "3/3 episodes succeeded" in err and "error analysis" in err
    assert "(0 plots, 1 trajectory strip)" in err  # not "1 trajectory strips"


def test_fidelity(tmp_path: Path) -> None:
    args = ["fidelity", "--split", "seen", "--limit", "2", "--seeds", "0", "--json", str(tmp_path / "f.json")]
    out, err = _split(*args)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert "Fidelity on seen (2 episodes" in lines[0] and not BAR_LINE.search(out)
    assert "report written to" in err and "report written to" not in out
