"""The report and the leaderboard show SR intervals (Wilson), computed by votabench.scoring.compare."""

from __future__ import annotations

from pathlib import Path

from results_helpers import make_run
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.leaderboard.build import _ranked, load_entries, render_html, render_markdown
from votabench.report import build_report
from votabench.scoring.compare import successes, wilson

LEADERBOARD = Path(__file__).resolve().parents[2] / "leaderboard"


def test_report_shows_a_wilson_interval_beside_each_sr(tmp_path):
    run = make_run(tmp_path / "replay", "replay", types=["Heat & Place", "Cool & Place"])
    res = build_report(run, tmp_path / "rep", n_trajectories=0, plots=False)
    md = res.markdown.read_text()
    row = next(line for line in md.splitlines() if line.startswith("| SR [95% interval, Wilson] |"))
    heat = res.summary["by_type"]["Heat & Place"]
    lo, hi = wilson(heat["n_success"], heat["n"])
    assert f"| {heat['sr']:.2f} [{lo:.2f}, {hi:.2f}] |" in row
    assert "| – |" in row  # the types the run does not have
    lo, hi = wilson(res.summary["n_success"], res.summary["n_episodes"])
    assert row.endswith(f"| {res.summary['sr']:.2f} [{lo:.2f}, {hi:.2f}] |")
    out = CliRunner().invoke(app, ["report", str(run), "--no-plots", "--trajectories", "0"])
    assert out.exit_code == 0 and "SR with 95% Wilson intervals:" in " ".join(out.output.split())


def test_leaderboard_marks_each_row_whose_interval_overlaps_the_row_above():
    entries = load_entries(LEADERBOARD / "submissions")
    md, page = render_markdown(entries), render_html(entries)
    assert "≈ = the row's overall SR has a 95% interval (Wilson)" in md and "A rank marked ≈" in page
    marked = unmarked = 0
    for split in ("seen", "unseen"):
        rows = _ranked(entries, split)
        # the ranked table only: up to the next section or the split's goal-condition table
        section = md.split(f"## {split.capitalize()} (")[1].split("\n## ")[0].split("\n### ")[0]
        names = [x.split(" | ")[0][2:] for x in section.splitlines()[4:] if x.startswith("| ")]
        assert len(names) == len(rows) and not names[0].endswith(" ≈")
        for above, row, name in zip(rows, rows[1:], names[1:], strict=False):
            cis = [
                wilson(successes(o.sr, o.n, o.n_success), o.n)
                for o in (above.sub.splits[split].overall, row.sub.splits[split].overall)
            ]
            overlap = cis[0][0] <= cis[1][1] and cis[1][0] <= cis[0][1]
            assert name.startswith(row.sub.label)
            assert name.endswith(" ≈") == overlap, (split, row.sub.label)
            marked += overlap
            unmarked += not overlap
    assert marked and unmarked  # the committed table has both kinds
    # the expert (100%) and the replay of the upstream plans (98.36%) are told apart on seen
    assert "| Replay (upstream expert plans) † (baseline) |" in md.split("## Unseen")[0]
    assert 'title="95% interval (Wilson): ' in page
