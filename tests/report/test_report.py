"""`votabench report` end to end: a run directory in, report.md + PNG plots + trajectory strips out."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image
from report_records import record, step
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.data import load_episodes
from votabench.report import ReportError, build_report, load_run, step_outcome_counts
from votabench.scoring.metrics import as_record


def _step(i, text, ok, msg=""):
    kind = "done" if "done" in text else "executed"
    return {
        "index": i,
        "step": text,
        "kind": kind,
        "success": ok,
        "message": msg,
        "counted": kind != "done",
        "feedback": "" if kind == "done" else ("success " if ok else f"failed because {msg}"),
    }


def _handmade_run(tmp: Path) -> Path:
    """Two replayed expert plans (successes) and two failures, one of them hitting the step limit."""
    eps = load_episodes("seen")[:4]
    lines = []
    for k, e in enumerate(eps):
        if k < 2:
            steps = [_step(i, s, True) for i, s in enumerate(e.expert_plan)]
            steps.append(_step(len(steps), "done", True))
            ok, end = True, "done"
        elif k == 2:
            steps = [
                _step(0, "pick up apple", False, "Robot is not holding any object"),
                _step(1, "done", True),
            ]
            ok, end = False, "done"
        else:
            steps = [_step(i, "find spaceship", False, "Cannot find Spaceship") for i in range(25)]
            ok, end = False, "step_limit"
        lines.append(
            json.dumps(
                {
                    "episode_id": e.id,
                    "split": "seen",
                    "task_type": e.task_type,
                    "type_label": e.type_label,
                    "seed": 0,
                    "success": ok,
                    "steps": steps,
                    "L": sum(s["counted"] for s in steps),
                    "expert_length": e.expert_length,
                    "end_reason": end,
                    "error": None,
                }
            )
        )
    run = tmp / "run"
    run.mkdir()
    (run / "manifest.json").write_text(
        json.dumps({"policy": "handmade", "split": "seen", "rules": "reference"})
    )
    (run / "episodes.jsonl").write_text("\n".join(lines) + '\n{"episode_id": "trunc')  # killed mid-write
    return run


def test_load_run_skips_a_truncated_line(tmp_path):
    run = load_run(_handmade_run(tmp_path))
    assert len(run.records) == 4 and run.bad_lines == [5]


def test_load_run_reads_through_the_one_reader(tmp_path):
    # rundir's policy: an old record version is migrated, a newer one is not read (listed as a bad line),
    # a repeated id keeps its last record at its first position
    run = _handmade_run(tmp_path)
    lines = (run / "episodes.jsonl").read_text().splitlines()[:4]
    first, second = json.loads(lines[0]), json.loads(lines[1])
    lines[0] = json.dumps({**first, "schema_version": 1})
    lines[1] = json.dumps({**second, "schema_version": 99})
    lines.append(json.dumps({**first, "success": False}))
    (run / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    got = load_run(run)
    assert [r.episode_id for r in got.records] == [
        first["episode_id"],
        *(json.loads(x)["episode_id"] for x in lines[2:4]),
    ]
    assert got.records[0].success is False and got.records[0].schema_version == 2
    assert got.bad_lines == [2]


def test_missing_run_dir_is_a_clear_error(tmp_path):
    with pytest.raises(ReportError, match="not a directory"):
        load_run(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReportError, match=r"episodes\.jsonl"):
        load_run(tmp_path / "empty")
    res = CliRunner().invoke(app, ["report", str(tmp_path / "nope")])
    assert res.exit_code != 0


def test_step_outcome_counts():
    recs = [
        record([step("find a"), step("x", False, "m"), step("done")], episode_id="a"),
        record([step("", False, kind="invalid")], episode_id="b"),
    ]
    assert step_outcome_counts([as_record(r) for r in recs]) == {
        "success": [1, 0, 0],
        "failed": [0, 1, 0],
        "invalid": [1, 0, 0],
        "done": [0, 0, 1],
    }


def test_report_from_handmade_records(tmp_path):
    run = _handmade_run(tmp_path)
    res = build_report(run, tmp_path / "out", n_trajectories=2)
    md = res.markdown.read_text()
    assert "| handmade |" in md and "Examine&Light SR" in md
    assert "| Dependency Error | 1 | 1 |" in md  # one failed episode, one erroneous step
    assert "| Affordance Error | 1 | 1 |" in md  # the first "find spaceship"; the repeats are inefficient
    assert "| Inefficient Error | 1 | 25 |" in md  # 24 repeated failures + the step limit
    assert "skipped 1 unreadable line" in md
    assert res.summary["n_episodes"] == 4 and res.summary["sr"] == 50.0
    for p in res.plots:
        with Image.open(p) as im:
            assert im.size[0] > 500 and im.size[1] > 200
    assert {p.name for p in res.plots} == {"sr_pl.png", "step_outcomes.png", "errors.png"}
    assert json.loads((tmp_path / "out" / "analysis.json").read_text())["analysis"]["n_failed"] == 2


def test_cli_report(tmp_path):
    run = _handmade_run(tmp_path)
    res = CliRunner().invoke(
        app, ["report", str(run), "--trajectories", "0", "--no-plots"], terminal_width=200
    )
    assert res.exit_code == 0, res.output
    assert "Overall" in res.output and "wrote" in res.output
    assert (run / "report" / "report.md").is_file()
    assert not (run / "report" / "sr_pl.png").exists()


@pytest.fixture(scope="module")
def random_run(tmp_path_factory):
    """A real run: the runner's `votabench eval --policy random --limit 12`."""
    out = tmp_path_factory.mktemp("eval") / "random"
    res = CliRunner().invoke(app, ["eval", "--policy", "random", "--limit", "12", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def test_report_on_a_real_random_run(random_run, tmp_path):
    res = CliRunner().invoke(
        app, ["report", str(random_run), "--out", str(tmp_path / "rep")], terminal_width=200
    )
    assert res.exit_code == 0, res.output
    md = (tmp_path / "rep" / "report.md").read_text()
    summary = json.loads((random_run / "summary.json").read_text())
    rep = json.loads((tmp_path / "rep" / "analysis.json").read_text())
    # the report recomputes the runner's numbers exactly
    assert rep["summary"]["sr"] == summary["sr"] and rep["summary"]["pl"] == summary["pl"]
    assert rep["summary"]["gc"] == summary["gc"] and rep["summary"]["plw_gc"] == summary["plw_gc"]
    assert rep["summary"]["n_episodes"] == 12
    # GC and PLW-GC beside SR and PL: in the table, in words, and per trajectory
    assert "| Overall SR | Overall PL | Overall GC | Overall PLW-GC |" in md
    assert md.count("goal conditions met: ") == 4
    assert "Overall" in res.output and "PLW-GC" in res.output
    a = rep["analysis"]
    assert a["n_failed"] == 12 - summary["n_success"]
    # random steps on a real world: every failed episode shows at least one classified error
    assert all(ep["errors"] for ep in a["episodes"])
    assert a["episodes_with"]["affordance"] > 0 and a["episodes_with"]["dependency"] > 0
    strips = sorted((tmp_path / "rep" / "trajectories").glob("*.png"))
    assert len(strips) == 4
    for p in strips:
        assert f"]({p.relative_to(tmp_path / 'rep').as_posix()})" in md
        with Image.open(p) as im:
            assert im.size[0] >= 2 * 256  # at least start + one step, side by side
    assert "re-executed step(s) differ" not in md  # the symbolic replay reproduces the recorded run
    assert "## Error analysis" in md and "### worst:" in md and "### typical" in md


def test_missing_matplotlib_is_a_clear_error(tmp_path, monkeypatch):
    import sys

    run = _handmade_run(tmp_path)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes `import matplotlib` raise ImportError
    with pytest.raises(ReportError, match="plots extra"):
        build_report(run, tmp_path / "out", n_trajectories=0)
    res = build_report(run, tmp_path / "out", n_trajectories=0, plots=False)  # still works without plots
    assert res.plots == [] and res.markdown.is_file()


def test_compare_two_runs(random_run, tmp_path):
    run = _handmade_run(tmp_path)
    cli = CliRunner()
    res = cli.invoke(app, ["report", str(random_run), str(run), "--trajectories", "0"], terminal_width=200)
    assert res.exit_code != 0 and "--out" in res.output  # several runs need --out
    out = tmp_path / "cmp"
    res = cli.invoke(
        app,
        ["report", str(random_run), str(run), "--out", str(out), "--trajectories", "0"],
        terminal_width=200,
    )
    assert res.exit_code == 0, res.output
    md = (out / "comparison.md").read_text()
    assert "| Method | Examine&Light SR |" in md
    # the handmade records have no goal-condition counts: their GC cells are empty, not 0
    assert "| Overall GC | Overall PLW-GC |" in md and md.split("| handmade |")[1].split("\n")[0].endswith(
        "| – | – |"
    )
    assert "| random |" in md and "| handmade |" in md
    assert "| | random | handmade |" in md  # the error table: one column per run
    assert (out / "random" / "report.md").is_file() and (out / "run" / "report.md").is_file()


def test_pick_failures_worst_typical_then_other_types():
    from votabench.report import pick_failures

    def ep(eid, label, n_errors, cats):
        return {"episode_id": eid, "type_label": label, "errors": [{}] * n_errors, "categories": cats}

    eps = [
        ep("a", "Heat & Place", 9, ["dependency"]),
        ep("b", "Heat & Place", 8, ["dependency"]),
        ep("c", "Cool & Place", 2, ["affordance"]),
        ep("d", "Heat & Place", 1, ["dependency"]),
    ]
    recs = {
        e["episode_id"]: as_record(record([], episode_id=e["episode_id"], type_label=e["type_label"]))
        for e in eps
    }
    got = pick_failures(eps, recs, 3)
    assert got[0] == ("worst", "a")
    assert got[1] == ("typical (dependency)", "b")  # median of a, b, d by length, then id
    assert got[2] == ("worst", "c")  # another task type before more Heat & Place
    assert pick_failures(eps, recs, 0) == [] and pick_failures([], recs, 3) == []


def test_a_comparison_of_two_runs_of_one_policy_names_them_by_run_as_compare_does(tmp_path):
    from votabench.runner import RunConfig, Runner
    from votabench.scoring.compare import name_runs

    runs = [tmp_path / "expert-seed0", tmp_path / "expert-seed1"]
    for seed, d in enumerate(runs):
        Runner(RunConfig(policy="expert", split="seen", limit=3, seed=seed), d, progress=False).run()
    assert name_runs(runs) == ["expert-seed0", "expert-seed1"]
    out = tmp_path / "cmp"
    args = ["report", *map(str, runs), "--out", str(out), "--trajectories", "0", "--no-plots"]
    res = CliRunner().invoke(app, args, terminal_width=200)
    assert res.exit_code == 0, res.output
    md = (out / "comparison.md").read_text()
    assert "| expert-seed0 |" in md and "| expert-seed1 |" in md and "| expert |" not in md
    assert "| | expert-seed0 | expert-seed1 |" in md  # the error table's columns
    table = res.stdout.split("wrote")[0]
    assert "expert-seed0" in table and "expert-seed1" in table  # the table printed on stdout too
