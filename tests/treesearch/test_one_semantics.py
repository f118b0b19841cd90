"""One episode semantics (issue 20): a candidate output gets the same verdict in collection as in `eval`.

The same outputs (a valid step, the unstripped ``" find apple"`` form, ``Action: []`` answers the
reference's parser raises on, an empty answer, a policy error, an infrastructure error, a raw response,
a wrongly cased step, a failing step and ``done``) go through the tree-search collector and through the
evaluator's runner (one episode per output, the output at the same point of the same episode), under
the reference rules and under a variant that changes every rule the verdicts depend on.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest
from votabench_treesearch.config import SearchConfig
from votabench_treesearch.search import PartsSpec, build_parts
from votabench_treesearch.tree import Candidate, SearchResult, search_episode

from votabench import answer
from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.data.models import Episode
from votabench.policies.base import AgentInput, JudgeRequest, PolicyOutput
from votabench.runner import RunConfig, Runner
from votabench.runs.records import EpisodeRecord
from votabench.world.expert import solve

RULES = [
    "reference",
    # every loop rule the verdicts depend on, the other way
    "reference:empty_brackets=drop,exception_feedback=error,first_step_exception=fail",
]

Verdict = tuple[Any, ...]  # (step text acted on, kind, step success, feedback, end reason, episode success)


def outputs(expert: str) -> list[str | PolicyOutput]:
    """The candidate outputs at a point whose expert step is ``expert``."""
    return [
        expert,  # the expert's step: executed (the only output that can succeed here)
        " " + expert,  # the reference dispatches it unstripped: no skill
        expert.upper(),  # the same words folded to upper case: no skill either
        answer.format(expert, "It is next."),  # a Reasoning/Action/Object answer: parsed
        "Action: []",  # the reference's parser raises on it
        PolicyOutput(step="", raw="Reasoning: hm\nAction: []\nObject: []"),
        "",  # an empty answer
        PolicyOutput(step=expert, error="the answer was cut off"),  # a policy error: unusable
        PolicyOutput(step="", error="connection reset by peer", infra=True),  # not the model's answer
        "open nothingness",  # a skill that fails
        "done",
    ]


class Script:
    """A non-privileged sampler that proposes :func:`outputs` of the expert's next step at every node
    of the expert's path, and acts an evaluator's episode: the expert's first ``depth`` steps, then
    ``output``, then ``done``."""

    name = "script"

    def __init__(self, plan: Sequence[str], depth: int = 0, output: str | PolicyOutput = "") -> None:
        self.plan, self.depth, self.output = [*plan, "done"], depth, output

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def sample(self, inp: AgentInput, k: int, temperature: float) -> list[str | PolicyOutput]:
        return outputs(self.plan[len(inp.history)])

    def act(self, inputs: Sequence[AgentInput]) -> list[str | PolicyOutput]:
        n = len(inputs[0].history)
        return [self.plan[n] if n < self.depth else self.output if n == self.depth else "done"]


class Full:
    """A non-privileged judge that rates every candidate 5: whatever executes may be expanded."""

    name = "full"

    def score(self, requests: Sequence[JudgeRequest]) -> list[float | None]:
        return [5.0] * len(requests)


@pytest.fixture(scope="module")
def case() -> tuple[Episode, list[str]]:
    """A train episode with a short expert plan (its plan from the seed-0 layout)."""
    b = SymbolicBackend()
    for e in load_episodes("train"):
        b.reset(e, 0)
        plan = solve(b.state, e)
        if plan and 3 <= len(plan) <= 5 and not b.goal_satisfied():
            return e, list(plan)
    raise AssertionError("no short train episode")


def collect(ep: Episode, plan: list[str], rules: str, *, merge: bool) -> SearchResult:
    """The collector along the expert's path: one node per level (the expert's child), K outputs each."""
    backend = SymbolicBackend(rules=rules)
    cfg = SearchConfig(k=len(outputs("x")), max_frontier=1, merge_identical=merge, max_nodes=len(plan) + 1)
    return search_episode(backend, ep, Script(plan), Full(), cfg, rules=backend.rules)


def collector_verdict(c: Candidate) -> Verdict:
    if c.record is None:  # not applied (an infrastructure error)
        return (None, None, None, None, c.end_reason, c.success)
    r = c.record
    return (r.step, r.kind, r.success, r.feedback, c.end_reason, c.success)


def eval_record(
    ep: Episode, plan: list[str], rules: str, depth: int, output: str | PolicyOutput
) -> EpisodeRecord:
    cfg = RunConfig(policy="script", split="train", episodes=[ep.id], rules=rules, lanes=1)
    run = Runner(cfg, None, progress=False, policy=Script(plan, depth, output))
    run.run()
    (rec,) = run.records
    return rec


def eval_verdict(rec: EpisodeRecord, depth: int) -> Verdict:
    if len(rec.steps) == depth:  # the output was not applied: the episode ended on it
        return (None, None, None, None, rec.end_reason, rec.success)
    s = rec.steps[depth]
    ended = len(rec.steps) == depth + 1
    return (
        s.step,
        s.kind,
        s.success,
        s.feedback,
        rec.end_reason if ended else None,
        rec.success if ended else None,
    )


@pytest.mark.parametrize("rules", RULES)
def test_every_output_gets_the_evaluators_verdict(case, rules) -> None:
    ep, plan = case
    res = collect(ep, plan, rules, merge=False)
    assert res.success and [ps.chosen.step for ps in res.path] == [*plan, "done"]
    nodes = {n.depth: n for n in res.nodes}
    assert sorted(nodes) == list(range(len(plan) + 1))  # one node per level: the expert's path
    for depth in (0, 1, len(plan)):  # the first output, one after a step, and the point of `done`
        expert = [*plan, "done"][depth]
        cands = nodes[depth].candidates
        assert len(cands) == len(outputs(expert))  # no merging: one candidate per output, in order
        for out, cand in zip(outputs(expert), cands, strict=True):
            want = eval_verdict(eval_record(ep, plan, rules, depth, out), depth)
            assert collector_verdict(cand) == want, f"depth {depth}, output {out!r}"


def test_the_verdicts_are_the_reference_rules(case) -> None:
    # What the shared verdicts are, so that the comparison above cannot pass on two equally wrong loops.
    ep, plan = case
    res = collect(ep, plan, "reference", merge=False)
    root, first = (next(n for n in res.nodes if n.depth == d) for d in (0, 1))
    by_out = root.candidates  # in the order of outputs(): no merging
    assert by_out[0].kind == "executed" and by_out[0].executed and by_out[0].end_reason is None
    for i in (1, 2, 4, 5, 6, 7):  # unstripped, upper case, parser crashes, empty, policy error
        assert by_out[i].kind == "invalid" and by_out[i].end_reason == "first_step_invalid", i
        assert not by_out[i].expanded
    assert by_out[1].step == " " + plan[0]  # executed as it came, not stripped
    assert by_out[7].step == "" and by_out[7].error == "the answer was cut off"
    assert by_out[8].kind is None and by_out[8].end_reason == "error"
    assert by_out[9].kind == "executed" and not by_out[9].executed and by_out[9].end_reason is None
    assert by_out[10].kind == "done" and by_out[10].end_reason == "done" and not by_out[10].executed
    # After a step, an invalid output does not end the episode; its feedback is the previous one (stale).
    unstripped = first.candidates[1]
    assert unstripped.kind == "invalid" and unstripped.end_reason is None
    assert unstripped.feedback == first.history[-1].feedback == "success "
    assert not unstripped.expanded  # executed=False: below tau whatever the judge says


@pytest.mark.parametrize("rules", RULES)
def test_merged_candidates_are_outputs_with_one_outcome(case, rules) -> None:
    ep, plan = case
    res = collect(ep, plan, rules, merge=True)
    root = next(n for n in res.nodes if n.depth == 0)
    # The expert's step and the raw answer that parses to it are one candidate; so are the two
    # `Action: []` answers; the upper-cased step is not merged with the expert's: its outcome differs.
    assert len(root.candidates) == len(outputs(plan[0])) - 2
    assert sum(c.n_samples for c in root.candidates) == len(outputs(plan[0]))
    verdicts = {collector_verdict(c) for c in root.candidates}
    want = {eval_verdict(eval_record(ep, plan, rules, 0, o), 0) for o in outputs(plan[0])}
    assert verdicts == want


def test_the_collector_builds_its_backend_and_sessions_under_one_rules_object() -> None:
    cfg = SearchConfig()
    spec = PartsSpec("noisy-expert", "oracle", backend_args={"rules": RULES[1]})
    parts = build_parts(spec, cfg)
    assert parts.backend.rules is parts.rules
    assert parts.rules.empty_brackets == "drop" and parts.rules.exception_feedback == "error"
