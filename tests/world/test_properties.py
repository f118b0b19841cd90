"""Property tests (hypothesis): no step text raises, snapshots round-trip exactly, goal checks are pure."""

from __future__ import annotations

import copy

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from votabench.backends.base import STEP_OUTCOMES
from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.world import facts
from votabench.world.skills import SKILLS

_EPISODES = load_episodes("seen")[::37] + load_episodes("unseen")[::41]
_WORDS = [*facts.PROMPT_VOCABULARY, "", "Apple", "the", "potato slice", "sink basin"]

skill_text = st.one_of(
    st.builds(lambda v, w: f"{v} {w}", st.sampled_from([*SKILLS, "drop", "done"]), st.sampled_from(_WORDS)),
    st.builds(
        lambda v, a, w: f"{v} {a} {w}",
        st.sampled_from(SKILLS),
        st.sampled_from(["a", "an", "the"]),
        st.sampled_from(_WORDS),
    ),
    st.text(max_size=30),
)
episode_index = st.integers(0, len(_EPISODES) - 1)
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(episode_index, st.integers(0, 5), st.lists(skill_text, max_size=30))
def test_random_step_text_never_raises(k, seed, texts):
    be = SymbolicBackend()
    be.reset(_EPISODES[k], seed)
    for t in texts:
        r = be.step(t)
        assert isinstance(r.success, bool)
        assert r.outcome in STEP_OUTCOMES and r.success == (r.outcome == "success")
        assert r.success == (r.message == "") or r.raised
        assert r.raised == (r.category in ("invalid", "exception"))
        assert isinstance(be.describe(), str)
    be.goal_satisfied()


@SETTINGS
@given(episode_index, st.lists(skill_text, max_size=12), st.lists(skill_text, max_size=12))
def test_snapshot_restore_round_trips_exactly_and_independently(k, before, after):
    ep = _EPISODES[k]
    be = SymbolicBackend()
    be.reset(ep, 0)
    for t in [*ep.expert_plan[: len(before)], *before]:
        be.step(t)
    snap = be.snapshot()
    frozen = copy.deepcopy(snap)
    text_before = be.describe()
    goal_before = be.goal_report()
    results = [be.step(t) for t in after]
    assert snap == frozen  # later steps never alias the snapshot
    be.restore(snap)
    assert be.snapshot() == frozen
    assert be.describe() == text_before and be.goal_report() == goal_before
    again = [be.step(t) for t in after]  # the same steps from the restored state give the same results
    assert again == results
    be.restore(snap)
    be.restore(snap)  # restoring twice is fine: restore copies out of the snapshot
    assert be.snapshot() == frozen


@SETTINGS
@given(episode_index, st.lists(skill_text, max_size=20))
def test_goal_checks_are_pure(k, texts):
    ep = _EPISODES[k]
    be = SymbolicBackend()
    be.reset(ep, 1)
    for t in [*texts, *ep.expert_plan]:
        be.step(t)
    snap = be.snapshot()
    first = be.goal_satisfied()
    report = be.goal_report()
    assert be.snapshot() == snap
    assert be.goal_satisfied() == first and be.goal_report() == report
    assert report.satisfied == first
    for cond in be.goal.conditions:
        a = cond.verify(be.state)
        assert cond.verify(be.state) == a and be.snapshot() == snap


def test_restoring_a_snapshot_of_another_world_is_refused():
    import pytest

    a, b = SymbolicBackend(), SymbolicBackend()
    a.reset(_EPISODES[0], 0)
    for other in _EPISODES[1:]:
        b.reset(other, 0)
        if len(b.state.loc) != len(a.state.loc):
            break
    with pytest.raises(ValueError, match="not one of this world"):
        a.restore(b.snapshot())
