"""GC and PLW-GC on the leaderboard: `submit` writes them from the run, `verify` recomputes them from the
planner outputs (whether the row claims them or not) and refuses a row whose claim differs; reported rows
cannot carry them; `build` shows them for the rows that have them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import reported_dict
from pydantic import ValidationError
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.leaderboard.checks import validate
from votabench.leaderboard.submission import Submission
from votabench.leaderboard.submit import build_submission
from votabench.leaderboard.verify import verify
from votabench.runner import RunConfig, Runner

N = 60


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The first 60 seen episodes of the random policy (GC > 0 from what holds at the start)."""
    out = tmp_path_factory.mktemp("runs") / "random-60"
    Runner(RunConfig(policy="random", split="seen", limit=N), out, progress=False).run()
    return out


@pytest.fixture(scope="module")
def row(run_dir: Path) -> dict[str, Any]:
    sub = build_submission([run_dir], name="gc-row", label="GC row", allow_partial=True)
    return sub.model_dump(mode="json", exclude_none=True)


def test_submit_writes_the_runs_gc_and_verify_reproduces_it(run_dir: Path, row: dict[str, Any]) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    seen = row["splits"]["seen"]
    assert summary["gc"] > 0
    assert seen["overall"]["gc"] == summary["gc"] and seen["overall"]["plw_gc"] == summary["plw_gc"]
    for label, t in summary["by_type"].items():
        if t["n"]:
            assert seen["by_type"][label]["gc"] == t["gc"], label
    sub = Submission.model_validate(row)
    assert validate(sub).ok
    result = verify(sub)
    assert result.ok, result.differences
    assert result.recomputed["seen"]["gc"] == pytest.approx(summary["gc"], abs=1e-12)


def test_a_row_claiming_another_gc_is_refused(row: dict[str, Any], tmp_path: Path) -> None:
    data = json.loads(json.dumps(row))
    seen = data["splits"]["seen"]
    label, t = next((k, v) for k, v in seen["by_type"].items() if v["n"] and v["gc"] < 99)
    true_gc, true_plw = t["gc"], seen["overall"]["plw_gc"]
    t["gc"] = true_gc + 1.0  # one type's GC claimed a point higher
    seen["overall"]["plw_gc"] = true_plw / 2
    sub = Submission.model_validate(data)
    assert validate(sub).ok  # consistent in itself: only re-execution shows the claims are false
    assert verify(sub).differences == [
        f"seen {label} GC: submitted {true_gc + 1:.4f}, re-executed {true_gc:.4f}",
        f"seen Overall PLW-GC: submitted {true_plw / 2:.4f}, re-executed {true_plw:.4f}",
    ]
    path = tmp_path / "gc-row.json"
    path.write_text(sub.dump_json())
    res = CliRunner().invoke(app, ["leaderboard", "verify", str(path)])
    assert res.exit_code == 1
    assert f"FAIL {path}: 2 difference(s)" in res.output
    assert f"  - seen {label} GC: submitted {true_gc + 1:.4f}, re-executed {true_gc:.4f}" in res.output


def test_a_row_without_gc_is_verified_and_verify_reports_the_recomputed_gc(
    run_dir: Path, row: dict[str, Any], tmp_path: Path
) -> None:
    data = json.loads(json.dumps(row))
    for sc in [*data["splits"]["seen"]["by_type"].values(), data["splits"]["seen"]["overall"]]:
        sc.pop("gc", None), sc.pop("plw_gc", None)
    path = tmp_path / "gc-row.json"
    path.write_text(Submission.model_validate(data).dump_json())
    res = CliRunner().invoke(app, ["leaderboard", "verify", str(path)])
    assert res.exit_code == 0, res.output
    summary = json.loads((run_dir / "summary.json").read_text())
    gc = f"GC {summary['gc']:.2f} PLW-GC {summary['plw_gc']:.2f}"
    assert f"seen SR {summary['sr']:.2f} PL {summary['pl']:.2f} {gc}" in res.output


def test_a_reported_row_cannot_carry_gc() -> None:
    data = reported_dict("seen")
    data["splits"]["seen"]["overall"]["gc"] = 50.0
    with pytest.raises(ValidationError, match="a reported row carries no GC or PLW-GC"):
        Submission.model_validate(data)


def test_build_shows_gc_for_the_rows_that_have_it(row: dict[str, Any], tmp_path: Path) -> None:
    site = tmp_path / "leaderboard"
    (site / "submissions").mkdir(parents=True)
    data = {**json.loads(json.dumps(row)), "label": "GC <row> | *x*"}
    (site / "submissions" / "gc-row.json").write_text(Submission.model_validate(data).dump_json())
    reported = reported_dict("seen", 100.0)
    (site / "submissions" / "test-row.json").write_text(json.dumps(reported))
    res = CliRunner().invoke(app, ["leaderboard", "build", "--dir", str(site)])
    assert res.exit_code == 0, res.output
    md = (site / "README.md").read_text()
    gc_part = md.split("### Seen: goal conditions", 1)[1]
    assert "| Method | Examine&Light GC | Examine&Light PLW-GC |" in gc_part
    overall = data["splits"]["seen"]["overall"]
    assert f"| {overall['gc']:.2f} | {overall['plw_gc']:.2f} |" in gc_part
    assert (
        "GC \\<row\\> \\| \\*x\\* † (partial: 60/549) |" in gc_part
        and "Test row" not in gc_part.split("##")[0]
    )
    page = (site / "index.html").read_text()
    assert 'id="table-seen-gc"' in page and "GC &lt;row&gt; | *x*" in page
    assert f'<td class="num ov">{overall["gc"]:.2f}</td>' in page
