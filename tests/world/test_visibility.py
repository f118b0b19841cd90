"""One visibility rule: ``describe()``'s text and the state agree on what the agent sees (hypothesis).

``WorldState.visible`` is the rule; ``scene_view`` groups what it admits and ``describe`` words it. Over
random seeded layouts and random walks of skills (opened containers, held containers, things on the
floor), the text must change when a visible object goes away and stay the same when a hidden one does.
"""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.world.describe import describe
from votabench.world.state import ABSENT, WorldState, scene_view

_EPISODES = load_episodes("seen")[::23] + load_episodes("unseen")[::29]
_SKILLS = ("find", "open", "close", "pick up", "put down", "slice", "turn on", "drop")


def _check(state: WorldState) -> None:
    lay = state.layout
    seen = {i for i in range(lay.n) if state.visible(i)}
    for i in range(lay.n):  # the rule equals its definition: at the agent's place and not shut in
        assert state.visible(i) == (state.site(i) == state.agent and not state.enclosed(i)), state.where(i)
    assert set(scene_view(state).visible) == seen  # the place's statics included
    text = describe(state)
    for i in lay.movables:
        if i == state.held:
            continue
        where = state.loc[i]
        state.loc[i] = ABSENT  # take it out of the world: only the text of a visible object may change
        try:
            changed = describe(state) != text
        finally:
            state.loc[i] = where
        assert changed == (i in seen), f"{lay.ids[i]} ({state.where(i)}), visible={i in seen}: {text}"


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, len(_EPISODES) - 1), st.integers(0, 50), st.integers(0, 30), st.data())
def test_describe_and_state_agree_on_what_is_visible(k, seed, n_plan, data):
    ep = _EPISODES[k]
    be = SymbolicBackend(observation="none")
    be.reset(ep, seed)
    words = list(be.state.layout.object_words)
    walk = [*ep.expert_plan[:n_plan]]
    walk += data.draw(
        st.lists(
            st.builds(lambda s, w: f"{s} {w}", st.sampled_from(_SKILLS), st.sampled_from(words)), max_size=12
        )
    )
    _check(be.state)
    for step in walk:
        be.step(step)
        _check(be.state)
