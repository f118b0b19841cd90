"""Where the suite finds the upstream data: the README's VOTABENCH_SOURCE, the old alias, the shared copy,
the download cache; and with none of them one skip reason and exit 0, never an error.

Each case runs the real tests/conftest.py in a throw-away repository layout (so that no ../shared lies
beside it unless the case puts one there) with a probe test that reports what the conftest chose.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from votabench.data.sources import UPSTREAM_COMMIT, source_files

REPO = Path(__file__).resolve().parents[1]
PROBE = """
import os

def test_probe(upstream_dir):
    print("SOURCE=" + os.environ["VOTABENCH_SOURCE"] + " FIXTURE=" + str(upstream_dir))
    assert os.environ["VOTABENCH_HOME"] != os.environ.get("REAL_HOME")  # tests never use the user's home

def test_data_loads():
    if not os.environ.get("PROBE_LOAD"):  # building the data takes seconds: two cases are enough
        return
    from votabench.data import load_episodes
    assert len(load_episodes("seen")) == 549
"""


def _layout(tmp_path: Path) -> Path:
    root = tmp_path / "clone"
    (root / "tests").mkdir(parents=True)
    shutil.copy(REPO / "tests" / "conftest.py", root / "tests" / "conftest.py")
    (root / "tests" / "test_probe.py").write_text(PROBE)
    # A module that loads data at import: without data it must be a skip, not a collection error.
    (root / "tests" / "test_import_time.py").write_text(
        "import os\nfrom votabench.data import load_episodes\n"
        "EPS = load_episodes('seen') if os.environ.get('PROBE_LOAD') else [0]\n\ndef test_n():\n"
        "    assert EPS\n"
    )
    return root


def _copy(upstream_dir: Path, dest: Path, skip: int = 0) -> Path:
    """A copy of the pinned files as symlinks (``skip`` leaves the first N out)."""
    for f in source_files()[skip:]:
        p = dest / f.path
        p.parent.mkdir(parents=True, exist_ok=True)
        p.symlink_to(upstream_dir / f.path)
    return dest


def _pytest(root: Path, tmp_path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    e = {k: v for k, v in os.environ.items() if not k.startswith("VOTABENCH_")}
    e["PYTHONPATH"] = os.pathsep.join([str(REPO), str(REPO / "plugins")])
    e.setdefault("VOTABENCH_HOME", str(tmp_path / "user-home"))  # the user's own (empty) home
    e.update(env)
    e["REAL_HOME"] = e["VOTABENCH_HOME"]
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-s", "-p", "no:cacheprovider", "tests"]
    return subprocess.run(cmd, cwd=root, env=e, capture_output=True, text=True, timeout=300)


def test_votabench_source_is_honoured(tmp_path: Path, upstream_dir: Path) -> None:
    src = _copy(upstream_dir, tmp_path / "my-copy").resolve()
    r = _pytest(_layout(tmp_path), tmp_path, VOTABENCH_SOURCE=str(src), PROBE_LOAD="1")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert f"SOURCE={src} FIXTURE={src}" in r.stdout and "3 passed" in r.stdout


def test_old_alias_still_works(tmp_path: Path, upstream_dir: Path) -> None:
    src = _copy(upstream_dir, tmp_path / "my-copy").resolve()
    r = _pytest(_layout(tmp_path), tmp_path, VOTABENCH_TEST_SOURCE=str(src))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert f"SOURCE={src} " in r.stdout


def test_shared_copy_beside_the_clone(tmp_path: Path, upstream_dir: Path) -> None:
    shared = _copy(upstream_dir, tmp_path / "shared" / "votabench-upstream")
    r = _pytest(_layout(tmp_path), tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert f"SOURCE={shared} " in r.stdout


def test_download_cache_of_the_users_home(tmp_path: Path, upstream_dir: Path) -> None:
    """`votabench data download` filled the user's cache: the tests read it in place, from a private home."""
    user_home = tmp_path / "user-home"
    cache = _copy(upstream_dir, user_home / "upstream" / UPSTREAM_COMMIT[:12])
    r = _pytest(_layout(tmp_path), tmp_path, VOTABENCH_HOME=str(user_home), PROBE_LOAD="1")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert f"SOURCE={cache} " in r.stdout and "3 passed" in r.stdout


def test_no_data_anywhere_skips_with_one_reason(tmp_path: Path) -> None:
    r = _pytest(_layout(tmp_path), tmp_path, PROBE_LOAD="1")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    skipped = [ln for ln in r.stdout.splitlines() if ln.startswith("SKIPPED")]
    assert len(skipped) == 1, r.stdout
    assert "no VoTa-Bench upstream data" in skipped[0] and "votabench data download" in skipped[0]
    assert "3 skipped" in r.stdout and "error" not in r.stdout.lower()


def test_incomplete_source_is_named_not_replaced(tmp_path: Path, upstream_dir: Path) -> None:
    _copy(upstream_dir, tmp_path / "shared" / "votabench-upstream")  # a complete one it must not fall back to
    src = _copy(upstream_dir, tmp_path / "partial", skip=2)
    r = _pytest(_layout(tmp_path), tmp_path, VOTABENCH_SOURCE=str(src), PROBE_LOAD="1")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    skipped = [ln for ln in r.stdout.splitlines() if ln.startswith("SKIPPED")]
    assert len(skipped) == 1 and f"VOTABENCH_SOURCE={src} is not a complete copy" in skipped[0]
    assert f"2 of {len(source_files())} missing" in skipped[0]
