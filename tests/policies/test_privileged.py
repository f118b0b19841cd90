"""Policies and judges never see the answer (issues 12.3, 20.5): a non-privileged policy's inputs and a
non-privileged judge's requests hold no upstream expert plan (nor anything else privileged: the whole
Episode, its goal parameters, the true state), wherever they are built (the runner, the tree-search
collector, a hand-made AgentInput or JudgeRequest); privileged policies (expert, replay, the collector's
noisy expert) and privileged judges (the oracle) still get the plan and the state, and still work."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any, ClassVar

import pytest

from votabench.data import load_episodes
from votabench.data.models import Episode, GoalParams
from votabench.policies.base import (
    AgentInput,
    EpisodeView,
    JudgePrivileged,
    JudgeRequest,
    PolicyOutput,
    is_privileged,
)
from votabench.policies.builtin import ExpertPolicy, ReplayPolicy
from votabench.runner import RunConfig, Runner
from votabench.world.state import WorldState

_ATOMS = (str, bytes, int, float, bool, type(None))


def walk(obj: Any, path: str = "input", seen: set[int] | None = None) -> Iterator[tuple[str, Any]]:
    """Every object reachable from ``obj`` through attributes (``__dict__`` and ``__slots__``), dict keys
    and values, and the items of lists, tuples and sets, with the path that reached it."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return
    seen.add(id(obj))
    yield path, obj
    if isinstance(obj, _ATOMS):
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from walk(k, f"{path}.key({k!r})", seen)
            yield from walk(v, f"{path}[{k!r}]", seen)
    elif isinstance(obj, (list, tuple, set, frozenset)):
        for i, v in enumerate(obj):
            yield from walk(v, f"{path}[{i}]", seen)
    else:
        names = set(getattr(obj, "__dict__", {}))
        for cls in type(obj).__mro__:
            slots = getattr(cls, "__slots__", ())
            names.update((slots,) if isinstance(slots, str) else slots)
        for name in sorted(names):
            if hasattr(obj, name):
                yield from walk(getattr(obj, name), f"{path}.{name}", seen)


def assert_no_answer(obj: Any, episode: Episode, own_steps: Sequence[str] = ()) -> None:
    """Nothing reachable from ``obj`` is privileged: no ``expert_plan`` (as a name or a value), no plan
    step text the policy did not say itself, no Episode, GoalParams or true world state."""
    plan_steps = set(episode.expert_plan) - set(own_steps)
    assert episode.expert_plan and plan_steps, "the check needs an episode with an upstream plan"
    for path, x in walk(obj):
        assert not path.endswith(("expert_plan", "'expert_plan')")), path
        assert not isinstance(x, (Episode, GoalParams, WorldState)), f"{path}: {type(x).__name__}"
        if isinstance(x, str):
            assert x not in plan_steps and x != "expert_plan", f"{path} = {x!r}: a step of the upstream plan"
        if isinstance(x, tuple) and x:
            assert x != episode.expert_plan, f"{path}: the upstream plan"


class Recorder:
    """A plain (non-privileged) policy that keeps everything it is given: finds the first two Object List
    words, then says done."""

    name = "recorder"
    inputs: ClassVar[list[AgentInput]] = []
    resets: ClassVar[list[Any]] = []

    def reset(self, episodes: Sequence[Any]) -> None:
        type(self).resets.append(list(episodes))

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        type(self).inputs.extend(inputs)
        return [
            PolicyOutput(
                step=f"find {i.observation.object_words[len(i.history)]}" if len(i.history) < 2 else "done"
            )
            for i in inputs
        ]


@pytest.fixture(scope="module")
def episodes() -> dict[str, Episode]:
    return {e.id: e for e in load_episodes("seen")[:6]}


def test_a_plain_policy_never_reaches_the_expert_plan(episodes) -> None:
    Recorder.inputs.clear()
    Recorder.resets.clear()
    assert not is_privileged(Recorder())
    cfg = RunConfig(policy="recorder", split="seen", episodes=list(episodes), lanes=3)
    Runner(cfg, None, progress=False, policy=Recorder()).run()
    assert len(Recorder.inputs) == 3 * len(episodes)  # every episode was asked three times
    for inp in Recorder.inputs:
        ep = episodes[inp.episode.id]
        assert isinstance(inp.episode, EpisodeView) and inp.privileged is None
        assert inp.episode.instruction == ep.instruction and inp.episode.task_type == ep.task_type
        assert_no_answer(inp, ep, own_steps=[h.step for h in inp.history])
    views = [v for batch in Recorder.resets for v in batch]
    assert sorted(v.id for v in views) == sorted(episodes)
    for v in views:
        assert_no_answer(v, episodes[v.id])


def test_the_walk_would_find_the_plan() -> None:
    # The check itself: the old input (the whole Episode, the true state) fails it.
    e = load_episodes("seen")[0]
    leaky = AgentInput(0, EpisodeView.of(e), None, [])  # type: ignore[arg-type]
    object.__setattr__(leaky, "episode", e)
    with pytest.raises(AssertionError, match=r"expert_plan|Episode"):
        assert_no_answer(leaky, e)
    with pytest.raises(AssertionError, match="a step of the upstream plan"):
        assert_no_answer({"notes": [e.expert_plan[2]]}, e)


def test_an_agent_input_made_with_an_episode_keeps_only_its_view() -> None:
    e = load_episodes("seen")[0]
    inp = AgentInput(0, e, None, [])  # type: ignore[arg-type]  # as third-party code may build one
    assert type(inp.episode) is EpisodeView and inp.episode.id == e.id
    assert_no_answer(inp, e)
    assert not hasattr(inp.episode, "expert_plan") and not hasattr(inp.episode, "goal")


class Sampler(Recorder):
    """The recorder as the collector's sampler."""

    def sample(self, inp: AgentInput, k: int, temperature: float) -> list[PolicyOutput]:
        return [self.act([inp])[0] for _ in range(k)]


class JudgeRecorder:
    """A judge that keeps everything it is given and rates every step 5 (so the search goes on)."""

    name = "judge-recorder"
    requests: ClassVar[list[JudgeRequest]] = []
    resets: ClassVar[list[Any]] = []

    def reset(self, episodes: Sequence[Any]) -> None:
        type(self).resets.append(list(episodes))

    def score(self, requests: Sequence[JudgeRequest]) -> list[float | None]:
        type(self).requests.extend(requests)
        return [5.0] * len(requests)


class PrivilegedJudgeRecorder(JudgeRecorder):
    privileged = True


def _collect(episodes: list[Episode], judge: Any, batched: bool) -> None:
    """The collector's own per-episode paths (one search at a time, or a batch of searches)."""
    from votabench_treesearch.config import SearchConfig
    from votabench_treesearch.search import Parts, run_batched, run_episode

    from votabench.backends.symbolic import SymbolicBackend

    backend = SymbolicBackend()
    parts = Parts(backend, Sampler(), judge, "recorder", judge.name, backend.rules)
    cfg = SearchConfig(k=2, max_nodes=3)
    if batched:
        outcomes = list(run_batched(parts, episodes, cfg, 2, lambda: SymbolicBackend(rules=backend.rules)))
    else:
        outcomes = [run_episode(parts, ep, cfg) for ep in episodes]
    assert [o.record["status"] for o in outcomes] and not any(o.record["error"] for o in outcomes)


@pytest.mark.parametrize("batched", [False, True])
def test_the_collector_gives_a_plain_sampler_and_a_plain_judge_no_plan(episodes, batched) -> None:
    Recorder.inputs.clear()
    JudgeRecorder.requests.clear()
    JudgeRecorder.resets.clear()
    eps = list(episodes.values())[:2]
    _collect(eps, JudgeRecorder(), batched)
    assert Recorder.inputs and JudgeRecorder.requests
    for inp in Recorder.inputs:
        assert inp.privileged is None
        assert_no_answer(inp, episodes[inp.episode.id], own_steps=[h.step for h in inp.history])
    for req in JudgeRecorder.requests:
        assert isinstance(req.episode, EpisodeView) and req.privileged is None
        own = [req.step, *(h.step for h in req.history)]  # the sampler's own steps
        assert_no_answer(req, episodes[req.episode.id], own_steps=own)
    views = [v for batch in JudgeRecorder.resets for v in batch]
    assert sorted(v.id for v in views) == sorted(e.id for e in eps)
    for v in views:
        assert_no_answer(v, episodes[v.id])


def test_a_privileged_judge_gets_the_episode_and_the_true_states(episodes) -> None:
    from votabench_treesearch.builtin import OracleJudge

    assert is_privileged(OracleJudge()) and not is_privileged(JudgeRecorder())
    PrivilegedJudgeRecorder.requests.clear()
    ep = next(iter(episodes.values()))
    _collect([ep], PrivilegedJudgeRecorder(), batched=False)
    assert PrivilegedJudgeRecorder.requests
    for req in PrivilegedJudgeRecorder.requests:
        secret = req.privileged
        assert isinstance(secret, JudgePrivileged) and secret.episode is ep
        assert isinstance(secret.before, WorldState) and isinstance(secret.after, WorldState)
        assert secret.before is not secret.after  # independent copies, not the backend's live state
        assert isinstance(req.episode, EpisodeView)  # the request itself is the plain one


def test_a_judge_request_made_with_an_episode_keeps_only_its_view() -> None:
    e = load_episodes("seen")[0]
    req = JudgeRequest(e, [], "find apple", True, "success ", "the apple is in view")  # type: ignore[arg-type]
    assert type(req.episode) is EpisodeView
    assert_no_answer(req, e, own_steps=["find apple"])


@pytest.mark.parametrize("policy", ["replay", "expert"])
def test_privileged_policies_still_get_the_plan_and_the_state(episodes, policy) -> None:
    short = [eid for eid, e in episodes.items() if len(e.expert_plan) < 25]
    cfg = RunConfig(policy=policy, split="seen", episodes=short, lanes=2)
    r = Runner(cfg, None, progress=False)
    r.run()
    assert len(r.records) == len(short) and all(x.success for x in r.records)
    if policy == "replay":
        for x in r.records:  # exactly the upstream plan, then done
            assert [s.step for s in x.steps] == [*episodes[x.episode_id].expert_plan, "done"]


def test_privileged_policies_say_what_they_miss_without_it() -> None:
    e = load_episodes("seen")[0]
    inp = AgentInput(0, e, None, [])  # type: ignore[arg-type]
    assert is_privileged(ReplayPolicy()) and is_privileged(ExpertPolicy())
    (out,) = ReplayPolicy().act([inp])
    assert out.step == "" and "privileged" in (out.error or "")
    (out,) = ExpertPolicy().act([inp])
    assert out.step == "" and "privileged" in (out.error or "")
