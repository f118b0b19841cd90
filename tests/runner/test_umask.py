"""Every file votabench writes has the mode the user's umask gives (issue 21.12): under 022 a colleague
sharing ``VOTABENCH_HOME`` or a run folder can read it, under 077 nobody else can. ``tempfile.mkstemp``
made the atomically written files (built data, manifest, summary, ``lf_*.json``) 0600 whatever the umask.
"""

from __future__ import annotations

import errno
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from votabench.cli.failures import describe
from votabench.io import atomic_write_text
from votabench.runs.rundir_lock import dir_lock

HERE = Path(__file__).resolve().parent


def modes(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): stat.S_IMODE(p.stat().st_mode) for p in root.rglob("*") if p.is_file()}


def with_umask(mask: int):
    def pre() -> None:
        os.umask(mask)

    return pre


def run(args: list[str], env: dict[str, str], mask: int) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "votabench", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        preexec_fn=with_umask(mask),
    )
    assert p.returncode == 0, p.stderr


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_data_build_eval_and_collect_honour_the_umask(mask, tmp_path):
    home = tmp_path / "home"  # a fresh data home: the build runs under the umask too
    env = dict(os.environ, VOTABENCH_HOME=str(home), COLUMNS="200")
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), env.get("PYTHONPATH", "")])
    evaluate = ["eval", "--policy", "expert", "--split", "seen", "--limit", "2", "--no-progress"]
    run([*evaluate, "--out", str(tmp_path / "run")], env, mask)
    collect = ["collect", "--policy", "noisy-expert", "--judge", "oracle", "--split", "train", "--limit", "2"]
    run([*collect, "--out", str(tmp_path / "col")], env, mask)

    written = {f"home/{k}": v for k, v in modes(home).items()}
    written |= {f"run/{k}": v for k, v in modes(tmp_path / "run").items()}
    written |= {f"col/{k}": v for k, v in modes(tmp_path / "col").items()}
    for name in ("home/built/build.json", "home/built/episodes-seen.json", "run/manifest.json"):
        assert name in written
    for name in ("run/summary.json", "run/episodes.jsonl", "col/lf_sft.json", "col/dataset_info.json"):
        assert name in written
    expected = 0o666 & ~mask
    assert {k: oct(v) for k, v in written.items() if v != expected} == {}


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_atomic_writes_and_lock_files_take_the_umask(mask, tmp_path):
    old = os.umask(mask)
    try:
        atomic_write_text(tmp_path / "a" / "f.json", "{}\n")
        with dir_lock(tmp_path / "a", "a test"):
            pass
    finally:
        os.umask(old)
    got = modes(tmp_path / "a")
    assert got and set(got.values()) == {0o666 & ~mask}, {k: oct(v) for k, v in got.items()}
    assert [p.name for p in (tmp_path / "a").iterdir() if p.name.endswith(".tmp")] == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads every file: no unreadable file to make")
def test_an_unreadable_data_file_is_named_as_unreadable_not_as_unwritable(votabench_home):
    f = votabench_home / "someone-elses.json"
    f.write_text("{}")
    f.chmod(0o200)
    try:
        msg, status = describe(PermissionError(errno.EACCES, "Permission denied", str(f))) or ("", 0)
    finally:
        f.unlink()
    assert status == 1 and "cannot read" in msg and "writable folder" not in msg
