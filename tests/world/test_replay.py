"""The one replay (votabench.loop.replay): recorded outputs re-executed through EpisodeSession and its
rules."""

from __future__ import annotations

import pytest

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.loop.replay import ReplayError, output_of, replay
from votabench.loop.session import EpisodeSession
from votabench.policies.base import PolicyOutput


@pytest.fixture(scope="module")
def episode():
    return next(e for e in load_episodes("seen") if len(e.expert_plan) <= 12)  # room for 3 more outputs


def _drive(episode, outputs, seed=0):
    s = EpisodeSession(SymbolicBackend(), episode, seed=seed)
    s.reset()
    for out in outputs:
        if s.step(out).finished:
            break
    return s.record()


def _same(a, b) -> bool:
    # wall times aside (the policy's time per step is not re-measured by a replay)
    def plain(r):
        d = r.model_dump(exclude={"timings"})
        d["steps"] = [{k: v for k, v in s.items() if k != "policy_s"} for s in d["steps"]]
        return d

    return plain(a) == plain(b)


def test_replaying_a_sessions_steps_gives_its_record(episode):
    outputs = [
        "find apple",
        PolicyOutput(step="", error="the model timed out"),  # invalid: stale feedback, counted in L
        "Action: fly\nObject: apple",  # a raw response that does not parse
        *episode.expert_plan,
        "done",
    ]
    original = _drive(episode, outputs)
    assert original.n_invalid == 2 and original.end_reason == "done"
    again = replay(SymbolicBackend(), episode, [output_of(s) for s in original.steps], seed=0)
    assert _same(again, original)


def test_the_sessions_rules_decide_not_a_second_copy(episode):
    # "done" anywhere in the text ends the episode (the reference's substring rule) ...
    rec = replay(SymbolicBackend(), episode, ["find apple", "undone"], seed=0)
    assert rec.end_reason == "done" and rec.L == 1
    # ... so outputs after it run past the end: an error, or left unexecuted when not strict
    with pytest.raises(ReplayError, match="ended after 2"):
        replay(SymbolicBackend(), episode, ["find apple", "undone", "find mug"], seed=0)
    rec = replay(SymbolicBackend(), episode, ["find apple", "undone", "find mug"], seed=0, strict=False)
    assert rec.n_outputs == 2
    # an invalid first output ends the episode there, as every episode does
    rec = replay(SymbolicBackend(), episode, ["fly", "find apple"], seed=0, strict=False)
    assert rec.end_reason == "first_step_invalid" and rec.n_outputs == 1
    # the output limit
    rec = replay(SymbolicBackend(), episode, ["find apple"] * 25, seed=0)
    assert rec.end_reason == "step_limit"


def test_an_unfinished_sequence_needs_its_recorded_end(episode):
    with pytest.raises(ReplayError, match="end without 'done'"):
        replay(SymbolicBackend(), episode, ["find apple"], seed=0)
    rec = replay(SymbolicBackend(), episode, ["find apple"], seed=0, end="timeout")
    assert rec.end_reason == "timeout" and not rec.success
    with pytest.raises(ReplayError, match="marked as ended by timeout"):
        replay(SymbolicBackend(), episode, ["find apple", "done"], seed=0, end="timeout")


def test_hooks_see_the_state_after_reset_and_after_each_output(episode):
    seen = []
    replay(
        SymbolicBackend(),
        episode,
        [*episode.expert_plan, "done"],
        seed=0,
        max_outputs=len(episode.expert_plan) + 1,
        on_reset=lambda s: seen.append(("reset", s.backend.goal_satisfied())),
        on_step=lambda s, st: seen.append((st.record.kind, s.backend.goal_satisfied())),
    )
    assert seen[0] == ("reset", False) and seen[-1] == ("done", True)
    assert len(seen) == len(episode.expert_plan) + 2


def test_every_record_of_a_real_run_replays_to_itself(tmp_path):
    from votabench.data import get_episode
    from votabench.runner import RunConfig, Runner
    from votabench.runs.rundir import read_run

    Runner(RunConfig(policy="random", split="seen", limit=8), tmp_path / "run", progress=False).run()
    manifest, records, _ = read_run(tmp_path / "run")
    assert manifest is not None and len(records) == 8
    for rec in records:
        again = replay(
            SymbolicBackend(rules=manifest.rules),
            get_episode(rec.episode_id, rec.split),
            [output_of(s) for s in rec.steps],
            rules=manifest.rules,
            seed=rec.seed,
        )
        assert _same(again, rec), rec.episode_id
