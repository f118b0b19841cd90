"""The search itself, the built-in sampler and judge, and the options, on the real symbolic backend."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from votabench_treesearch.builtin import NoisyExpertPolicy, OracleJudge
from votabench_treesearch.config import SearchConfig, SearchConfigError
from votabench_treesearch.search import TreeSearchCollector
from votabench_treesearch.tree import search_episode

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.loop.session import step_feedback
from votabench.policies.base import AgentInput, HistoryItem, PolicyOutput, Privileged
from votabench.policies.parsing import parse_response
from votabench.world.expert import solve


@pytest.fixture(scope="module")
def episodes() -> list:
    return load_episodes("train")[:12]


def _inp(backend: SymbolicBackend, ep, history=()) -> AgentInput:
    obs = backend.reset(ep, 0)
    hist = []
    for s in history:
        r = backend.step(s)
        prev = hist[-1].feedback if hist else None
        hist.append(
            HistoryItem(
                step=s, feedback=step_feedback(r, raised=r.raised, previous=prev, rules=backend.rules)
            )
        )
    return AgentInput(
        lane=0, episode=ep, observation=obs, history=hist, privileged=Privileged(ep, backend.state)
    )


def test_noisy_expert_is_seeded_and_temperature_zero_is_the_expert(episodes) -> None:
    b = SymbolicBackend(observation="text")
    ep = episodes[0]
    inp = _inp(b, ep)
    plan = solve(b.state, ep)
    pol = NoisyExpertPolicy(seed=3)
    a = [o.step for o in pol.sample(inp, 20, 0.8)]
    assert a == [o.step for o in NoisyExpertPolicy(seed=3).sample(inp, 20, 0.8)]
    assert a != [o.step for o in NoisyExpertPolicy(seed=4).sample(inp, 20, 0.8)]
    assert plan[0] in a and len(set(a)) > 1  # the expert step, and wrong ones
    assert {o.step for o in pol.sample(inp, 10, 0.0)} == {plan[0]}
    for o in pol.sample(inp, 20, 0.8):
        # The raw answer is the SFT format and parses back to the step it claims.
        parsed = parse_response(o.raw, inp.observation.object_words)
        assert o.raw.startswith("Reasoning: ")
        if parsed.ok:
            assert parsed.step == o.step
        if o.meta["kind"] != "expert":
            assert o.step != plan[0]


def test_noisy_expert_needs_the_true_state(episodes) -> None:
    b = SymbolicBackend(observation="text")
    inp = _inp(b, episodes[0])
    with pytest.raises(Exception, match="must declare privileged = True"):  # a wrapper that did not
        NoisyExpertPolicy().sample(dataclasses.replace(inp, privileged=None), 2, 0.8)
    assert inp.privileged is not None
    no_state = dataclasses.replace(inp, privileged=dataclasses.replace(inp.privileged, state=None))
    with pytest.raises(Exception, match="true state, which this backend does not expose"):
        NoisyExpertPolicy().sample(no_state, 2, 0.8)


def test_oracle_scores_progress_redundancy_and_regress(episodes) -> None:
    from votabench.policies.base import JudgePrivileged, JudgeRequest

    b = SymbolicBackend(observation="text")
    ep = episodes[0]
    b.reset(ep, 0)
    plan = solve(b.state, ep)
    before = b.state.copy()
    snap = b.snapshot()

    def req(step: str) -> JudgeRequest:
        b.restore(snap)
        r = b.step(step)
        feedback = step_feedback(r, raised=r.raised, previous=None, rules=b.rules)
        secret = JudgePrivileged(ep, before, b.state.copy())
        return JudgeRequest(ep, [], step, r.success, feedback, b.describe(), None, secret)

    scores = OracleJudge().score([req(plan[0]), req("open nothingness")])
    assert scores == [5.0, 2.0]  # the expert's step progresses; a failed step changes nothing
    with pytest.raises(Exception, match="true states"):
        OracleJudge().score([dataclasses.replace(req(plan[0]), privileged=None)])


def test_search_finds_a_valid_path_and_merges_duplicates(episodes) -> None:
    cfg = SearchConfig()
    b = SymbolicBackend(observation="text")
    res = search_episode(b, episodes[1], NoisyExpertPolicy(), OracleJudge(), cfg, rules=b.rules)
    assert res.success and res.path[-1].chosen.step == "done"
    for ps in res.path:
        steps = [c.step for c in ps.node.candidates]
        assert len(steps) == len(set(steps))  # merged
        assert sum(c.n_samples for c in ps.node.candidates) == cfg.k
        if not ps.chosen.done:
            assert ps.chosen.r_total is not None and ps.chosen.r_total >= cfg.tau
    assert res.stats.nodes >= len(res.path)
    assert res.stats.nodes == len(res.nodes)
    # Every executed candidate was judged once; `done` is decided by the goal check, and a failed step
    # (r_total <= 2.5 < tau whatever the judge says) is not sent to the judge.
    cands = [c for n in res.nodes for c in n.candidates]
    assert res.stats.judge_calls == sum(1 for c in cands if not c.done and c.executed) > 0
    assert all(c.scored_by == "goal" for c in cands if c.done)
    assert all(c.scored_by == "unjudged" and c.r_proc is None for c in cands if not c.done and not c.executed)
    assert any(not c.executed for c in cands)


def test_budgets_stop_the_search(episodes) -> None:
    b = SymbolicBackend(observation="text")
    ep = episodes[2]
    r = search_episode(b, ep, NoisyExpertPolicy(), OracleJudge(), SearchConfig(max_nodes=1), rules=b.rules)
    assert r.status == "budget-nodes" and r.stats.nodes == 1 and not r.path
    r = search_episode(
        b, ep, NoisyExpertPolicy(), OracleJudge(), SearchConfig(max_judge_calls=0), rules=b.rules
    )
    assert r.status == "budget-judge" and r.stats.judge_calls == 0
    r = search_episode(b, ep, NoisyExpertPolicy(), OracleJudge(), SearchConfig(max_depth=2), rules=b.rules)
    assert r.status == "max-depth"


def test_temperature_zero_search_is_the_expert_plan(episodes) -> None:
    b = SymbolicBackend(observation="text")
    ep = episodes[3]
    b.reset(ep, 0)
    plan = solve(b.state, ep)
    r = search_episode(
        b, ep, NoisyExpertPolicy(), OracleJudge(), SearchConfig(k=3, temperature=0.0), rules=b.rules
    )
    assert [ps.chosen.step for ps in r.path] == [*plan, "done"]
    assert r.stats.nodes == len(plan) + 1 and r.stats.judge_calls == len(plan)
    assert r.stats.samples == 3 * (len(plan) + 1) and r.stats.candidates == len(plan) + 1


@pytest.mark.parametrize(
    "bad",
    [
        {"k": 0},
        {"alpha": 1.5},
        {"tau": 6},
        {"max_depth": 26},
        {"max_frontier": 0},
        {"rejected_from": "x"},
        {"observation": "rgb"},
        {"temperature": -1},
    ],
)
def test_config_validation(bad) -> None:
    with pytest.raises(SearchConfigError, match=next(iter(bad))):
        SearchConfig(**bad)
    with pytest.raises(SearchConfigError, match="unknown"):
        SearchConfig.from_dict({"kk": 1})


@pytest.mark.parametrize(
    "bad",
    [
        {"workers": 0},  # once: no actor started, and the collection ended at once with nothing searched
        {"in_flight": 0},
        {"workers": 1.5},
        {"cpus_per_worker": -1},
        {"gpus_per_worker": float("nan")},
        {"address": 6379},
        {"nodes": 2},
    ],
)
def test_bad_ray_options_fail_when_the_collector_is_made(bad) -> None:
    with pytest.raises(SearchConfigError, match=next(iter(bad))):
        TreeSearchCollector(executor="ray", ray=bad)


def test_ray_options_fill_in_the_defaults() -> None:
    coll = TreeSearchCollector(executor="ray", ray={"workers": 3, "cpus_per_worker": 0.5, "address": "auto"})
    assert coll.ray == {
        "address": "auto",
        "workers": 3,
        "cpus_per_worker": 0.5,
        "gpus_per_worker": 0.0,
        "in_flight": 2,
    }


def test_r_total_is_the_papers_mix() -> None:
    cfg = SearchConfig()
    assert cfg.r_total(5, True) == 5.0 and cfg.r_total(2.5, True) == 3.75 and cfg.r_total(5, False) == 2.5
    assert SearchConfig(alpha=1.0).r_total(4, False) == 4.0


class _Flaky:
    """A real sampling policy that breaks on one episode (as a model server might)."""

    name = "flaky"
    privileged = True  # it wraps the noisy expert, which reads the true state

    def __init__(self, bad: str) -> None:
        self.bad, self.inner = bad, NoisyExpertPolicy()

    def reset(self, episodes) -> None:
        return None

    def act(self, inputs):
        return self.inner.act(inputs)

    def sample(self, inp, k, temperature) -> list[PolicyOutput]:
        if inp.episode.id == self.bad:
            raise ConnectionError("server went away")
        return self.inner.sample(inp, k, temperature)


def test_a_failing_episode_is_recorded_and_the_run_goes_on(episodes, tmp_path: Path) -> None:
    from votabench import registry

    registry.policies.register("flaky-test", lambda **kw: _Flaky(episodes[1].id))
    coll = TreeSearchCollector("flaky-test", "oracle")
    summary = coll.collect(episodes[:3], tmp_path / "out")
    assert summary["n_episodes"] == 3 and summary["status"].get("error") == 1
    assert "ConnectionError: server went away" in summary["errors"][0]["error"]
    assert summary["n_success"] == 2


class _Unsure:
    """A real judge whose answers never contain a score (as a model judge's can)."""

    name = "unsure"

    def score(self, requests) -> list[float | None]:
        return [None for _ in requests]


def test_unparsable_judge_answers_count_as_zero(episodes) -> None:
    b = SymbolicBackend(observation="text")
    r = search_episode(b, episodes[0], NoisyExpertPolicy(), _Unsure(), SearchConfig(), rules=b.rules)
    assert r.status == "exhausted" and r.stats.nodes == 1  # 2.5 < tau: nothing can be expanded
    judged = [c for c in r.root.candidates if c.scored_by == "judge"]
    assert judged and all(c.r_proc is None and c.r_total == 2.5 for c in judged)


def test_rejected_from_all_adds_the_good_siblings(episodes) -> None:
    from votabench_treesearch.extract import build_rows

    b = SymbolicBackend(observation="text")
    n_below = n_all = 0
    for ep in episodes[:6]:
        res = search_episode(b, ep, NoisyExpertPolicy(), OracleJudge(), SearchConfig(), rules=b.rules)
        below = build_rows(res, SearchConfig(), "oracle", "noisy-expert")
        every = build_rows(res, SearchConfig(rejected_from="all"), "oracle", "noisy-expert")
        assert all(r["rejected_score"] is None or r["rejected_score"] < 3.75 for r in below.action)
        assert len(every.sft) == len(below.sft)
        n_below, n_all = n_below + len(below.action), n_all + len(every.action)
    assert n_all >= n_below > 0


def test_max_frontier_bounds_each_level(episodes) -> None:
    b = SymbolicBackend(observation="text")
    cfg = SearchConfig(merge_states=False, k=8, temperature=1.6)

    def wide_levels(ep) -> bool:  # unbounded, some level holds several nodes
        depths = [
            n.depth
            for n in search_episode(b, ep, NoisyExpertPolicy(), OracleJudge(), cfg, rules=b.rules).nodes
        ]
        return len(depths) > len(set(depths))

    # The first episode whose unbounded tree is wide (which ones are depends on layouts and the expert).
    ep = next((e for e in episodes if wide_levels(e)), None)
    assert ep is not None, "no episode gives a tree with several nodes on one level"
    cfg = dataclasses.replace(cfg, max_frontier=1)
    narrow = search_episode(b, ep, NoisyExpertPolicy(), OracleJudge(), cfg, rules=b.rules)
    depths = [n.depth for n in narrow.nodes]
    assert len(depths) == len(set(depths)) > 1  # one node per level


def test_an_episode_solved_at_reset_is_skipped(episodes) -> None:
    # Pin a layout that is the world after the expert's plan: the goal holds right at reset. (A plain
    # pick-and-place goal: a layout file pins placements and object states, not the sticky heated/cooled
    # sets, which only steps create.)
    ep = next(e for e in load_episodes("train") if e.task_type == "pick_and_place_simple")
    b = SymbolicBackend(observation="text")
    b.reset(ep, 0)
    for step in solve(b.state, ep):
        b.step(step)
    assert b.goal_satisfied()
    pinned = SymbolicBackend(observation="text", layout=b.layout_dict())
    r = search_episode(pinned, ep, NoisyExpertPolicy(), OracleJudge(), SearchConfig(), rules=pinned.rules)
    assert r.status == "solved-at-start" and not r.path and r.stats.nodes == 0
    r = search_episode(
        pinned,
        ep,
        NoisyExpertPolicy(),
        OracleJudge(),
        SearchConfig(skip_solved_start=False),
        rules=pinned.rules,
    )
    assert r.success and [ps.chosen.step for ps in r.path] == ["done"]
