"""A resume reads records through the one reader (votabench.runs.rundir.read_run), after repairing a torn
tail."""

from __future__ import annotations

import json

import pytest

from votabench.runner import RunConfig, RunError, Runner

CFG = dict(policy="expert", split="seen", limit=4, lanes=2)


def _partial_run(tmp_path):
    out = tmp_path / "run"
    Runner(RunConfig(**CFG), out, progress=False).run()
    lines = (out / "episodes.jsonl").read_text().splitlines(keepends=True)
    return out, lines


def test_a_torn_tail_is_cut_and_the_resume_redoes_that_episode(tmp_path):
    out, lines = _partial_run(tmp_path)
    (out / "episodes.jsonl").write_text("".join(lines[:2]) + lines[2][:40])  # killed mid-write
    res = Runner(RunConfig(**CFG), out, resume=True, progress=False).run()
    assert res.n_skipped == 2 and res.n_new == 2 and res.summary["complete"]
    ids = [json.loads(x)["episode_id"] for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(ids) == len(set(ids)) == 4


@pytest.mark.parametrize(
    "bad, message",
    [("not json\n", "line 2 is corrupt"), ('{"episode_id": "x", "success": "maybe"}\n', "episodes.jsonl:2")],
)
def test_a_damaged_complete_line_refuses_the_resume_naming_it(tmp_path, bad, message):
    out, lines = _partial_run(tmp_path)
    (out / "episodes.jsonl").write_text(lines[0] + bad + "".join(lines[1:2]))
    with pytest.raises(RunError, match=message) as e:
        Runner(RunConfig(**CFG), out, resume=True, progress=False).run()
    assert "move" in str(e.value) and "aside" in str(e.value)
