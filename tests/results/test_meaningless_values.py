"""Issue 21, item 9d: schema-valid but meaningless record values. ``expert_length`` null stopped
``compare`` with a traceback, -7 gave PL 86.25 on an expert run, 1e30 and 10**30 an OverflowError in
``results``. Reproduced first: a count out of range (or not a whole number) is a record that does not
validate, named by file and line; an episode without L* is left out of PL, and compare says so."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from results_helpers import make_run

from votabench.runs.rundir import RunDirError
from votabench.scoring import compare as cmp
from votabench.scoring import results

LIMIT = 30


@pytest.fixture(scope="module")
def expert(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_run(tmp_path_factory.mktemp("runs") / "expert", "expert", limit=LIMIT)


def _edited(run: Path, to: Path, field: str, raw: str) -> Path:
    """A copy of ``run`` whose first record has ``field`` set to the JSON text ``raw``."""
    shutil.copytree(run, to)
    lines = (to / "episodes.jsonl").read_text().splitlines()
    rec: dict[str, Any] = json.loads(lines[0])
    rec[field] = "@@"
    lines[0] = json.dumps(rec).replace('"@@"', raw)
    (to / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return to


def _compare(*runs: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "votabench", "compare", *map(str, runs)],
        capture_output=True,
        text=True,
        env={**os.environ, "COLUMNS": "200"},
        timeout=300,
        check=False,
    )


@pytest.mark.parametrize(
    ("field", "raw", "why"),
    [
        ("expert_length", "-7", "expert_length: Input should be greater than or equal to 0"),
        ("expert_length", "1e30", "expert_length: Input should be a valid integer"),
        ("expert_length", "1" + "0" * 30, "expert_length: Input should be less than or equal to 10000"),
        ("expert_length", "true", "expert_length: Input should be a valid integer"),
        ("L", "-3", "L: Input should be greater than or equal to 0"),
        ("n_outputs", "1" + "0" * 30, "n_outputs: Input should be less than or equal to 10000"),
    ],
)
def test_a_meaningless_count_is_a_record_that_does_not_validate(
    expert: Path, tmp_path: Path, field: str, raw: str, why: str
) -> None:
    bad = _edited(expert, tmp_path / "bad", field, raw)
    res = _compare(expert, bad)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert f"{bad}/episodes.jsonl:1: not a valid episode record ({why})" in res.stderr, res.stderr
    with pytest.raises(RunDirError, match=r"episodes\.jsonl:1: not a valid episode record"):
        results.episodes(bad)
    # Read leniently, the line is left out and said so; no number is made of it.
    frame = results.episodes(bad, strict=False)
    assert len(frame) == LIMIT - 1 and frame.pl_weight.between(0, 1).all()


def test_an_episode_without_expert_length_is_left_out_of_pl_and_said_so(expert: Path, tmp_path: Path) -> None:
    none = _edited(expert, tmp_path / "none", "expert_length", "null")
    res = _compare(expert, none)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    assert "1 of the 30 shared episodes have no expert_length (L*) in some run" in res.stdout + res.stderr
    result = cmp.compare([cmp.load_group("a", [expert]), cmp.load_group("b", [none])], resamples=50)
    overall = next(r for r in result["rows"] if r["label"] == "Overall")
    assert overall["n"] == LIMIT and overall["n_pl"] == LIMIT - 1
    assert overall["groups"]["b"]["pl"]["mean"] == pytest.approx(100.0)  # the expert's PL, not a guess
    frame = results.episodes(none)
    assert frame.expert_length.isna().sum() == 1 and frame.pl_weight.isna().sum() == 1


def test_episodes_whose_expert_length_differs_between_runs_are_left_out_of_pl(
    expert: Path, tmp_path: Path
) -> None:
    other = _edited(expert, tmp_path / "other", "expert_length", "99")
    result = cmp.compare([cmp.load_group("a", [expert]), cmp.load_group("b", [other])], resamples=50)
    overall = next(r for r in result["rows"] if r["label"] == "Overall")
    assert overall["n_pl"] == LIMIT - 1
    assert any("have different expert_length (L*) values" in w for w in result["warnings"])
