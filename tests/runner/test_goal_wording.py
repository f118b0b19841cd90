"""``goal_wording="template"``: the policy reads the template wording of each goal, the goal checker is the
same, the manifest records the choice and a resume refuses to change it."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from votabench.cli.failures import run_app
from votabench.cli.main import app
from votabench.data import load_episodes
from votabench.data.build import template_instruction
from votabench.policies.base import AgentInput, PolicyOutput
from votabench.policies.prompts import PromptBuilder
from votabench.runner import RunConfig, RunError, Runner, make_policy


class PromptedExpert:
    """The expert's steps, and the zero-shot prompt each first step would have been asked with."""

    privileged = True

    def __init__(self) -> None:
        self.expert = make_policy("expert")
        self.prompts = PromptBuilder("zero-shot")
        self.first_prompt: dict[str, str] = {}

    def reset(self, episodes: Sequence[Any]) -> None:
        self.expert.reset(episodes)

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        for i in inputs:
            if not i.history:
                self.first_prompt[i.episode.id] = self.prompts(i)
        return list(self.expert.act(inputs))


def _goal_line(prompt: str) -> str:
    return next(line for line in prompt.splitlines() if "goal" in line.lower())


def test_the_prompt_reads_the_template_wording_of_the_same_goal(tmp_path: Path) -> None:
    episodes = load_episodes("seen")[:12]
    ids = [e.id for e in episodes]
    seen: dict[str, dict[str, str]] = {}
    for wording in ("human", "template"):
        policy = PromptedExpert()
        cfg = RunConfig(policy="expert", split="seen", episodes=ids, goal_wording=wording)
        res = Runner(cfg, tmp_path / wording, policy=policy, progress=False).run()
        assert res.summary["n_episodes"] == 12
        seen[wording] = policy.first_prompt
    differ = 0
    for e in episodes:
        templated = template_instruction(e.task_type, e.goal, e.repeat_idx)
        assert e.instruction in _goal_line(seen["human"][e.id])
        assert templated in _goal_line(seen["template"][e.id])
        if templated != e.instruction:
            differ += 1
            assert e.instruction not in seen["template"][e.id]
            assert templated not in seen["human"][e.id]
    assert differ >= 10  # human goals, worded otherwise than the templates
    # the two annotations of one trial (#0, #1) get the train episodes' two templates, as train builds them
    assert _goal_line(seen["template"][ids[0]]) != _goal_line(seen["template"][ids[1]])


def test_the_manifest_records_it_and_a_resume_refuses_a_change(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cfg = RunConfig(policy="expert", split="seen", limit=2, goal_wording="template")
    Runner(cfg, out, progress=False).run()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["goal_wording"] == "template"
    # the selection and its hash stay the data's episodes (what submit and verify check against)
    assert manifest["episode_ids"] == [e.id for e in load_episodes("seen")[:2]]
    with pytest.raises(RunError, match=r"goal_wording \(was 'template', now 'human'\) differs"):
        Runner(RunConfig(policy="expert", split="seen", limit=2), out, resume=True, progress=False).run()
    again = Runner(cfg, out, resume=True, progress=False).run()
    assert again.n_skipped == 2 and again.n_new == 0


def test_an_older_manifest_without_it_resumes_as_human(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cfg = RunConfig(policy="expert", split="seen", limit=2)
    Runner(cfg, out, progress=False).run()
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["config"]["goal_wording"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert Runner(cfg, out, resume=True, progress=False).run().n_skipped == 2
    with pytest.raises(RunError, match="goal_wording"):
        Runner(RunConfig(policy="expert", split="seen", limit=2, goal_wording="template"), out, resume=True,
               progress=False).run()  # fmt: skip


@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_the_expert_succeeds_on_the_same_episodes_in_both_wordings(tmp_path: Path, split: str) -> None:
    summary, outcome = {}, {}
    for wording in ("human", "template"):
        cfg = RunConfig(policy="expert", split=split, goal_wording=wording)
        runner = Runner(cfg, tmp_path / wording, progress=False)
        summary[wording] = runner.run().summary
        outcome[wording] = {r.episode_id: (r.success, [s.step for s in r.steps]) for r in runner.records}
    assert summary["human"]["n_episodes"] == len(load_episodes(split))
    assert summary["human"]["sr"] > 90  # the expert solves nearly all: a real check of the goal checker
    for key in ("n_success", "sr", "pl"):
        assert summary["template"][key] == summary["human"][key]
    assert outcome["template"] == outcome["human"]


def test_the_eval_command_takes_it_and_refuses_an_unknown_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["eval", "--policy", "expert", "--split", "seen", "--limit", "1"]
    assert run_app(app, [*base, "--goal-wording", "template", "--out", str(tmp_path / "ok")]) == 0
    assert json.loads((tmp_path / "ok" / "manifest.json").read_text())["config"]["goal_wording"] == "template"
    capsys.readouterr()
    assert run_app(app, [*base, "--goal-wording", "robot", "--out", str(tmp_path / "bad")]) != 0
    err = capsys.readouterr().err
    assert err == "error: goal_wording must be one of human, template, not 'robot'\n"
    assert not (tmp_path / "bad").exists()
