"""An omitted --seed is seed 0 and is recorded exactly like --seed 0 (runs stay combinable)."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from votabench.cli.main import app


def _manifest(out):
    return json.loads((out / "manifest.json").read_text())["config"]


def test_omitted_seed_is_recorded_as_seed_zero(tmp_path):
    runner = CliRunner()
    a, b = tmp_path / "a", tmp_path / "b"
    base = ["eval", "--policy", "random", "--limit", "2", "--no-progress"]
    assert runner.invoke(app, [*base, "--out", str(a)]).exit_code == 0
    assert runner.invoke(app, [*base, "--seed", "0", "--out", str(b)]).exit_code == 0
    ma, mb = _manifest(a), _manifest(b)
    assert ma["policy_args"] == mb["policy_args"] == {"seed": 0}
    assert ma["seed"] == mb["seed"] == 0
