"""``votabench train`` takes its --out's lock: a second writer is refused before any model is loaded."""

from __future__ import annotations

from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.runs.rundir_lock import DirectoryLockedError, dir_lock


def test_train_on_a_directory_in_use_is_refused(tmp_path):
    out = tmp_path / "run"
    (tmp_path / "no-model").mkdir()  # exists, so the option checks pass and the lock is what refuses
    (tmp_path / "no-model" / "config.json").write_text("{}")
    with dir_lock(out, "train"):  # another training (here: this process) writes there
        args = ["--model", str(tmp_path / "no-model"), "--data", str(tmp_path / "no-data"), "--out", str(out)]
        res = CliRunner().invoke(app, ["train", "sft", *args, "--no-progress"])
    assert isinstance(res.exception, DirectoryLockedError), res.output
    assert "is in use by train (pid" in str(res.exception)
