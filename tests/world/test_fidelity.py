"""Upstream expert plans replay to the goal, and the project's expert solves every episode (Must show)."""

from __future__ import annotations

import pytest

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.loop.fidelity import expert_episode, replay_episode


@pytest.fixture(scope="module")
def backend() -> SymbolicBackend:
    return SymbolicBackend(observation="none")


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_upstream_plans_replay_to_the_goal(backend, split, seed):
    eps = load_episodes(split)
    results = [(e, replay_episode(backend, e, seed)) for e in eps]
    failures = [f"{e.id}: {r['reason']}" for e, r in results if not r["success"]]
    assert len(failures) <= 0.01 * len(eps), "\n".join(failures)
    # Every step succeeded in THOR, so every step succeeds here (a plunger used to start in a closed
    # cabinet), and no goal holds before the first step (121 episode-seeds used to).
    failed_steps = [(e.id, f) for e, r in results for f in r["failed_steps"]]
    assert not failed_steps
    assert not [e.id for e, r in results if r["goal_at_reset"]]
    # Plans longer than the budget are the only ones that fail under the 25-output limit.
    over = {e.id for e in eps if len(e.expert_plan) > 25}
    limited = {e.id for e, r in results if r["success"] and not r["success_within_limit"]}
    assert limited <= over


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_expert_solves_every_valid_episode_within_lstar(backend, split, seed):
    eps = load_episodes(split)
    results = [(e, expert_episode(backend, e, seed)) for e in eps]
    failures = [f"{e.id}: {r['reason']}" for e, r in results if not r["success"] and e.expert_length <= 25]
    assert not failures, "\n".join(failures)
    longer = [e.id for e, r in results if r["success"] and r["length"] > e.expert_length]
    assert len(longer) <= 0.05 * len(eps), longer


def test_expert_solves_a_sample_of_train_episodes(backend):
    train = load_episodes("train")
    sample = train[:: max(1, len(train) // 400)]
    results = [(e, expert_episode(backend, e, 0)) for e in sample]
    failures = [f"{e.id}: {r['reason']}" for e, r in results if not r["success"]]
    assert len(failures) <= 0.01 * len(sample), "\n".join(failures)


def test_expert_from_a_mid_episode_state(backend):
    """From any state along an upstream plan, the expert still reaches the goal."""
    from votabench.world.expert import solve

    for e in load_episodes("seen")[::25]:
        for cut in (1, len(e.expert_plan) // 2, len(e.expert_plan) - 1):
            backend.reset(e, 0)
            for s in e.expert_plan[:cut]:
                backend.step(s)
            plan = solve(backend.state, e)
            for s in plan:
                backend.step(s)
            assert backend.goal_satisfied(), (e.id, cut, plan, backend.goal_report())


def test_expert_returns_nothing_when_the_goal_holds(backend):
    from votabench.world.expert import solve

    e = load_episodes("unseen")[0]
    backend.reset(e, 0)
    for s in e.expert_plan:
        backend.step(s)
    assert backend.goal_satisfied()
    assert solve(backend.state, e) == []


def test_fidelity_selects_splits_and_spreads_train_episodes():
    from votabench.loop.fidelity import sample_train, select_episodes

    eps = select_episodes("valid", limit=3)
    assert [e.split for e in eps] == ["seen"] * 3 + ["unseen"] * 3
    assert select_episodes("unseen") == load_episodes("unseen")
    with pytest.raises(ValueError, match="seen, unseen, valid"):
        select_episodes("test")
    train = load_episodes("train")
    assert sample_train(0) == []
    picked = sample_train(4)
    assert len({e.id for e in picked}) == 4 and picked[0] == train[0]
    assert train.index(picked[-1]) >= len(train) // 2  # spread over the split, not its first four
