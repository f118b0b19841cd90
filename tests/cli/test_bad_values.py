"""Every command given bad values ends with one line naming what to change: no traceback, exit != 0.

The table runs each case in-process through the same entry point as the ``votabench`` script
(``votabench.cli.failures.run_app``); a few cases run as real subprocesses, and the file-system faults
(a read-only folder, a full disk) use real tmpfs mounts where the machine allows them (root).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from votabench.cli.failures import run_app
from votabench.cli.main import app

HUNDRED = "x" * 100


@pytest.fixture(scope="module")
def ws(tmp_path_factory) -> dict[str, str]:
    """Paths the cases refer to: a file, an unrelated folder, a fake checkpoint, finished runs."""
    from votabench.runner import RunConfig, Runner

    root = tmp_path_factory.mktemp("bad-values")
    (root / "afile").write_text("not a folder\n")
    (root / "notckpt").mkdir()
    (root / "notckpt" / "notes.txt").write_text("an unrelated folder\n")
    (root / "ckpt").mkdir()
    (root / "ckpt" / "config.json").write_text("{}")  # passes the path checks; never loaded here
    full = root / "full"
    Runner(RunConfig(policy="expert", split="seen"), full, progress=False).run()
    bad = root / "badutf8"
    shutil.copytree(full, bad)
    lines = (bad / "episodes.jsonl").read_bytes().split(b"\n")
    lines[3] = lines[3][:-2] + b'\xff"}'
    (bad / "episodes.jsonl").write_bytes(b"\n".join(lines))
    small = root / "small"
    Runner(RunConfig(policy="expert", split="seen", limit=2), small, progress=False).run()
    return {k: str(root / k) for k in ("afile", "notckpt", "ckpt", "full", "badutf8", "small")} | {
        "root": str(root)
    }


# (command line, a part of the one-line message). {name} is a path of the `ws` fixture.
CASES = [
    # data
    ("data build --source /nonexistent --force", "/nonexistent is not a folder"),
    ("data download --workers 0", "--workers"),
    ("data status --verbos", "No such option"),
    ("data nosuchcommand", "No such command"),
    # eval
    ("eval -p expert --split valid", "seen, unseen, train"),
    ("eval -p expert --split SEEN2", "seen, unseen, train"),
    ("eval -p expert --out {afile}", "is a file"),
    ("eval -p expert --out {afile}/sub", "which is a file"),
    ("eval -p expert --episodes @/nonexistent", "/nonexistent: no such file or directory"),
    ("eval -p openai --model m --base-url http://[::1", "not a valid URL"),
    ("eval -p openai --model m --base-url localhost:8000", "not an http(s) URL"),
    ("eval -p expert --episode-timeout -1", "seconds > 0"),
    ("eval -p expert --episode-timeout nan", "seconds > 0"),
    ("eval -p expert --step-timeout inf", "or 0 (no limit)"),
    ("eval -p expert --seed -1", "integers >= 0"),
    ("eval -p expert --types juggle", "unknown task type"),
    ("eval -p nosuchpolicy --limit 1 --out {root}/e1", "unknown policy 'nosuchpolicy'"),
    ("eval -p expert --policy-arg foo=1 --limit 1 --out {root}/e2", "does not take option(s) foo"),
    ("eval -p expert --policy-arg novalue --limit 1 --out {root}/e3", "key=value"),
    ("eval -p hf --limit 1 --out {root}/e4", "needs --model"),
    ("eval -p expert --observation smell --limit 1 --out {root}/e5", "text, image, both, none"),
    ("eval -p expert --rules nosuchrules --limit 1 --out {root}/e6", "--rules"),
    ("eval -p expert --backend nosuchbackend --limit 1 --out {root}/e7", "unknown backend"),
    ("eval -p expert --episodes nosuchid --out {root}/e8", "nosuchid"),
    ("eval -p expert --limit 1 --out {notckpt}", "holds no votabench run"),
    ("eval -p expert --limit 3 --out {small}", "pass --resume"),
    ("eval -p expert --limit 3 --out {small} --resume", "differ from the recorded run"),
    ("eval -p expert --resume", "--resume needs --out"),
    ("eval -p expert --lanes 0", "--lanes"),
    # collect
    ("collect --split valid", "seen, unseen, train"),
    ("collect --out {afile}", "is a file"),
    ("collect --out {root}/c1 --limit 1 --policy-arg noise=abc", "noise='abc' must be a number"),
    ("collect --out {root}/c2 --limit 1 --types zzz", "unknown task type 'zzz'"),
    ("collect --out {root}/c3 --limit 1 --judge nosuchjudge", "unknown judge"),
    ("collect --out {root}/c4 --base-url http://[::1", "not a valid URL"),
    ("collect --out {root}/c5 --seed -3", "integers >= 0"),
    ("collect-export /nonexistent", "not a directory"),
    # report
    ("report /nonexistent", "not a directory"),
    ("report {notckpt}", "episodes.jsonl"),
    ("report {small} {full}", "--out"),
    ("report {small} --trajectories -1", "--trajectories"),
    # fidelity, list
    ("fidelity --split test", "choose seen, unseen or valid"),
    ("fidelity --seeds a,b", "integers"),
    ("list zz", "splits, types, policies, judges, backends"),
    # leaderboard, submit
    ("leaderboard validate --dir {root}/nolb", "no files given"),
    ("leaderboard build --dir {afile}", "no submissions"),
    ("leaderboard schema --out {afile}", "already exists"),
    # (--baseline: the workspace's runs are the expert's, a privileged policy)
    ("submit {full} --baseline --name Bad_Name --out {root}/s1.json", "name: 'Bad_Name'"),
    ("submit {full} --baseline --name ok --label " + HUNDRED + " --out {root}/s2.json", "label:"),
    ("submit {badutf8} --name ok --out {root}/s3.json", "episodes.jsonl:4: not UTF-8"),
    ("submit {small} --name ok --out {root}/s4.json", "the whole split"),
    ("submit /nonexistent --name ok", "is not a directory (expected a run directory"),
    # train (refused before torch loads)
    ("train sft --model /nonexistent --data {root} --out {root}/t1", "/nonexistent does not exist"),
    ("train sft --model {notckpt} --data {root} --out {root}/t2", "no config.json"),
    ("train sft --model {afile} --data {root} --out {root}/t3", "is a file"),
    ("train dpo --model {ckpt} --data {root} --out {afile}", "is a file"),
    (
        "train d2po --model {ckpt} --data {root} --out {root}/t4 --resume /nonexistent",
        "'last' or a checkpoint",
    ),
    ("train sft --model {ckpt} --data {root} --out {root}/t5 --beta 0.1", "dpo/d2po only"),
    ("train sft --data {root} --out {root}/t6", "--model"),
    # compare
    ("compare {root}/nonexistent-a {root}/nonexistent-b", "is not a directory"),
    ("cache stats --cache {afile}", "is not a directory"),
    ("cache clear --cache {afile}", "is not a directory"),
    ("view {root}/nonexistent", "is not a directory (expected a run directory"),
    ("view {full} {full}", "give --out FILE (or --serve) to view two runs"),
    ("eval -p expert --cache {afile}", "--cache"),
    # tiny-model
    ("tiny-model foo --out {root}/m1", "'text', 'vlm'"),
    ("tiny-model text --out {afile}", "is a file"),
]


def _one_line_error(code: int, out: str, err: str) -> str:
    assert code != 0, out + err
    assert "Traceback" not in out + err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    return lines[0]


@pytest.mark.parametrize(("cmd", "says"), CASES, ids=[c for c, _ in CASES])
def test_bad_value_gives_one_line(cmd, says, ws, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # a default output folder would land here
    argv = [part.format(**ws) for part in cmd.split(" ")]
    before = set(Path(ws["root"]).iterdir())
    code = run_app(app, argv)
    captured = capsys.readouterr()
    line = _one_line_error(code, captured.out, captured.err)
    assert says in line, line
    assert not list(tmp_path.iterdir()), "a refused command left files behind"
    if argv[0] != "collect":  # (the collector opens its folder before it builds the policy)
        assert set(Path(ws["root"]).iterdir()) == before, "a refused command left files behind"


def test_every_command_group_has_a_case():
    from typer.main import get_command

    names = set(get_command(app).commands)  # type: ignore[attr-defined]
    covered = {c.split(" ")[0] for c, _ in CASES}
    assert names <= covered, f"no bad-value case for: {sorted(names - covered)}"


def test_split_is_case_insensitive(tmp_path, capsys):
    out = tmp_path / "run"
    code = run_app(app, ["eval", "-p", "expert", "--split", "Seen", "--limit", "1", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    assert json.loads((out / "manifest.json").read_text())["config"]["split"] == "seen"


# ------------------------------------------------------------------------------- real subprocesses
def _cli(*args: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "votabench", *args],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "COLUMNS": "200", **env},
    )


def test_the_script_prints_one_line_and_debug_shows_the_traceback(tmp_path):
    p = _cli("eval", "-p", "expert", "--split", "valid")
    assert p.returncode == 2 and _one_line_error(p.returncode, p.stdout, p.stderr)
    assert "'valid' is not one of: seen, unseen, train" in p.stderr
    p = _cli("eval", "-p", "expert", "--episodes", "@/nonexistent", VOTABENCH_DEBUG="1")
    assert p.returncode != 0 and "Traceback" in p.stderr  # for bug reports
    (tmp_path / "f").write_text("")
    p = _cli("collect", "--out", str(tmp_path / "f" / "x"), "--limit", "1")
    assert "which is a file" in _one_line_error(p.returncode, p.stdout, p.stderr)


def test_a_bug_keeps_its_traceback(monkeypatch, capsys):
    import votabench.cli.listing as listing

    def broken(reg):
        raise RuntimeError("a bug")

    monkeypatch.setattr(listing, "_registry_rows", broken)
    with pytest.raises(RuntimeError, match="a bug"):
        run_app(app, ["list", "policies"])


# ----------------------------------------------------------------------------- file-system faults
def _sh(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(cmd), capture_output=True, text=True)


@contextlib.contextmanager
def tmpfs(path: Path, size: str):
    """A real tmpfs of ``size`` at ``path`` (root only); skips where mounting is not allowed."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root to mount a tmpfs")
    path.mkdir(parents=True, exist_ok=True)
    r = _sh("mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path))
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield path
    finally:
        _sh("umount", "-l", str(path))


def _remount(path: Path, opts: str) -> None:
    r = _sh("mount", "-o", f"remount,{opts}", str(path))
    assert r.returncode == 0, r.stderr


def test_read_only_folders(tmp_path, capsys, monkeypatch):
    with tmpfs(tmp_path / "ro", "16m") as ro:
        done = ro / "done"
        assert run_app(app, ["eval", "-p", "expert", "--limit", "5", "--out", str(done)]) == 0
        home = ro / "home"
        home.mkdir()
        _remount(ro, "ro")
        capsys.readouterr()

        code = run_app(app, ["eval", "-p", "expert", "--limit", "5", "--out", str(ro / "new")])
        assert "read-only file system" in _one_line_error(code, *capsys.readouterr())

        # a finished run resumed in a read-only folder: nothing to write, so it just reports
        code = run_app(app, ["eval", "-p", "expert", "--limit", "5", "--out", str(done), "--resume"])
        err = capsys.readouterr().err
        assert code == 0, err
        assert "5 episodes were already recorded, 0 run now" in err

        code = run_app(app, ["report", str(done), "--no-plots"])
        line = _one_line_error(code, *capsys.readouterr())
        assert "cannot write the report" in line and "--out DIR" in line
        code = run_app(app, ["report", str(done), "--no-plots", "--out", str(tmp_path / "rep")])
        assert code == 0 and (tmp_path / "rep" / "report.md").is_file()
        capsys.readouterr()

        monkeypatch.setenv("VOTABENCH_HOME", str(home))
        code = run_app(app, ["data", "build", "--force"])
        line = _one_line_error(code, *capsys.readouterr())
        assert "read-only file system" in line and "VOTABENCH_HOME" in line


def test_disk_full_mid_run_then_resume(tmp_path, capsys):
    with tmpfs(tmp_path / "small", "64k") as small:
        run = small / "run"
        code = run_app(app, ["eval", "-p", "expert", "--split", "seen", "--out", str(run), "--no-progress"])
        line = _one_line_error(code, *capsys.readouterr())
        assert "no space left on device" in line and f"--resume --out {run}" in line
        kept = [json.loads(x) for x in (run / "episodes.jsonl").read_bytes().split(b"\n")[:-1]]
        assert kept  # the episodes finished before the disk filled are on disk

        _remount(small, "size=16m")  # space freed: the same command with --resume finishes the run
        code = run_app(
            app, ["eval", "-p", "expert", "--split", "seen", "--out", str(run), "--no-progress", "--resume"]
        )
        assert code == 0, capsys.readouterr().err
        ids = [json.loads(x)["episode_id"] for x in (run / "episodes.jsonl").read_text().splitlines()]
        assert len(ids) == len(set(ids)) == 549
        assert json.loads((run / "summary.json").read_text())["complete"]


def test_disk_full_message_without_a_mount(tmp_path, capsys, monkeypatch):
    """Where no tmpfs can be mounted: the same error path, the fault injected at the record write."""
    from votabench.runner import RunDir

    real = RunDir.append
    calls = {"n": 0}

    def append(self, record):
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, record)

    monkeypatch.setattr(RunDir, "append", append)
    run = tmp_path / "run"
    code = run_app(app, ["eval", "-p", "expert", "--limit", "10", "--out", str(run), "--no-progress"])
    line = _one_line_error(code, *capsys.readouterr())
    assert "no space left on device" in line and "--resume" in line
    assert len((run / "episodes.jsonl").read_text().splitlines()) == 3
