"""Replanning with the expert is consistent: it resumes from the state, it never starts over.

Along the expert's own plan, the fresh plan after each executed step is exactly one step shorter than
before (the oracle judge of the tree search scores a step by the plan length before and after it, so
any slack here would be noise in its preference data). After one wrong step the fresh plan still
reaches the goal, and it costs at most what undoing that step costs.
"""

from __future__ import annotations

import random

import pytest

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.data.models import Episode
from votabench.world.expert import ExpertError, solve
from votabench.world.skills import SKILLS

# One wrong step costs at most two steps to undo: put back what it picked up and find the put target
# again, or find back the place it walked away from and open what it closed. A *failed* wrong step
# changes nothing but the put target (every step but open / put down clears it), so it costs at most
# the one `find` that sets the target again. The one exception is a `slice` of an object that was
# already heated / cooled / cleaned: its slices are new objects, so the treatment is lost.
MAX_WRONG_STEP_COST = 2


def _valid() -> list[Episode]:
    return load_episodes("seen") + load_episodes("unseen")


def _train_sample(n: int = 500) -> list[Episode]:
    return random.Random(0).sample(load_episodes("train"), n)


def _replan_mismatches(backend: SymbolicBackend, episodes: list[Episode], seed: int = 0) -> list[str]:
    """Execute each expert plan step by step; list every state whose fresh plan is not one shorter."""
    bad: list[str] = []
    for ep in episodes:
        backend.reset(ep, seed)
        plan = solve(backend.state, ep)
        for k, step in enumerate(plan):
            backend.step(step)
            rest = plan[k + 1 :]
            try:
                again = solve(backend.state, ep)
            except ExpertError as e:
                bad.append(f"{ep.id} after {plan[: k + 1]}: {e}")
                break
            if len(again) != len(rest):
                bad.append(f"{ep.id} after {plan[: k + 1]}: the rest {rest} ({len(rest)}), replan {again}")
        if not backend.goal_satisfied():
            bad.append(f"{ep.id}: the expert plan {plan} does not reach the goal")
    return bad


@pytest.fixture(scope="module")
def backend() -> SymbolicBackend:
    return SymbolicBackend(observation="none")


@pytest.mark.parametrize("split", ["valid", "train"])
def test_each_expert_step_shortens_the_fresh_plan_by_one(backend, split):
    episodes = _valid() if split == "valid" else _train_sample()
    assert len(episodes) == (1195 if split == "valid" else 500)
    bad = _replan_mismatches(backend, episodes)
    assert not bad, f"{len(bad)} inconsistent replans, e.g.\n" + "\n".join(bad[:5])


@pytest.mark.parametrize(
    "rules", ["strict", "reference:microwave_requires_closed=false", "free", "reference:lamp_visibility=room"]
)
def test_replanning_is_consistent_under_other_rules(rules):
    bad = _replan_mismatches(SymbolicBackend(rules=rules, observation="none"), _valid()[::6])
    assert not bad, f"{len(bad)} inconsistent replans under {rules}, e.g.\n" + "\n".join(bad[:5])


def test_a_find_that_ends_at_a_closed_container_is_not_repeated(backend):
    """`find knife` that ends at the drawer holding it leaves only the drawer to open."""
    checked = 0
    for ep in _valid()[::3]:
        backend.reset(ep, 0)
        plan = solve(backend.state, ep)
        for k, step in enumerate(plan[:-1]):
            backend.step(step)
            if step.startswith("find ") and plan[k + 1].startswith("open "):
                again = solve(backend.state, ep)
                assert len(again) == len(plan) - k - 1 and again[0] != step, (ep.id, plan[: k + 1], again)
                checked += 1
    assert checked >= 30


@pytest.mark.parametrize("kind", ["heat", "cool", "clean"])
def test_an_object_in_the_appliance_is_treated_where_it_is(backend, kind):
    """Once the target is in the microwave / fridge / sink, the fresh plan does not pick it up again
    before treating it, and once treated (sticky) it is not treated again."""
    task = f"pick_{kind}_then_place_in_recep"
    treat = {"heat": "turn on microwave", "cool": "close fridge", "clean": "turn on faucet"}[kind]
    checked = 0
    for ep in [e for e in _valid() if e.task_type == task][:40]:
        backend.reset(ep, 0)
        plan = solve(backend.state, ep)
        if treat not in plan:
            continue
        t = plan.index(treat)
        puts = [k for k in range(t) if plan[k].startswith("put down")]
        if not puts:  # the object was in the appliance from the start
            continue
        for step in plan[: puts[-1] + 1]:  # ... up to the put into the appliance
            backend.step(step)
        again = solve(backend.state, ep)
        assert len(again) == len(plan) - puts[-1] - 1 and treat in again, (ep.id, plan, again)
        i = again.index(treat)
        assert not any(s.startswith("pick up") for s in again[:i]), (ep.id, again)
        for step in again[: i + 1]:
            backend.step(step)
        after = solve(backend.state, ep)
        assert treat not in after and len(after) == len(again) - i - 1, (ep.id, again, after)
        checked += 1
    assert checked >= 20


@pytest.mark.parametrize("split", ["valid", "train"])
def test_after_one_wrong_step_the_fresh_plan_reaches_the_goal(backend, split):
    episodes = _valid() if split == "valid" else _train_sample()
    bad: list[str] = []
    costs: dict[int, int] = {}
    for ep in episodes:
        rng = random.Random(ep.id)  # seeded per episode: the same wrong steps in any order or subset
        backend.reset(ep, 0)
        plan = solve(backend.state, ep)
        k = rng.randrange(len(plan))
        backend.reset(ep, 0)
        for step in plan[:k]:
            backend.step(step)
        aimed = backend.state.cur_receptacle is not None
        wrong = plan[k]
        while wrong == plan[k]:
            wrong = f"{rng.choice(SKILLS)} {rng.choice(backend.state.layout.object_words)}"
        result = backend.step(wrong)
        rest = plan[k:]
        try:
            again = solve(backend.state, ep)
        except ExpertError as e:
            bad.append(f"{ep.id} after {plan[:k]} + {wrong!r}: {e}")
            continue
        for step in again:
            backend.step(step)
        if not backend.goal_satisfied():
            bad.append(f"{ep.id} after {plan[:k]} + {wrong!r}: the replan {again} misses the goal")
            continue
        cost = len(again) - len(rest)
        costs[cost] = costs.get(cost, 0) + 1
        if not result.success:
            limit = int(aimed)
        elif wrong.startswith("slice "):
            # slicing a heated / cooled / cleaned object loses the treatment (the slices are new
            # objects): then no longer than starting over
            limit = max(MAX_WRONG_STEP_COST, len(plan) - len(rest))
        else:
            limit = MAX_WRONG_STEP_COST
        if cost > limit:
            bad.append(
                f"{ep.id} after {plan[:k]} + {wrong!r} ({'ok' if result.success else 'failed'}): "
                f"the rest {rest}, replan {again} (+{cost} > +{limit})"
            )
    assert not bad, f"{len(bad)} bad replans after a wrong step, e.g.\n" + "\n".join(bad[:5])
    # the wrong steps really perturb: some cost a step, some (an `open` the plan needed) save one
    assert costs.get(1, 0) > 0.05 * len(episodes) and costs.get(-1, 0) > 0
