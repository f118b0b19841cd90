"""gymnasium: every registered id passes check_env and is deterministic; the expert solves through it."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence

import votabench  # noqa: F401  (registers the ids)
from votabench.loop.env import ENV_IDS
from votabench.world.expert import solve

IDS = sorted(ENV_IDS)


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes_without_warnings(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an unexpected gymnasium warning is a failure
        check_env(env.unwrapped)
    env.close()


def test_check_env_with_images():
    env = gym.make("VoTaBench/Seen-v0", observation="both")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert obs["image"].dtype == np.uint8 and obs["image"].ndim == 3 and obs["image"].shape[2] == 3
    assert obs["image"].std() > 0  # a drawn schematic, not a blank placeholder
    assert isinstance(obs["visible"], str) and obs["visible"]


def rollout(env_id, seed, n_episodes=3, n_steps=8):
    """Random-action rollouts (skills over the Object List), every value recorded."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    rng = np.random.default_rng(seed)
    trace = []
    obs, info = env.reset(seed=seed)
    for _ in range(n_episodes):
        trace.append((obs, info))
        for _ in range(n_steps):
            words = obs["object_list"]
            skill = ["find", "pick up", "put down", "open", "close", "turn on", "slice"][rng.integers(7)]
            obs, reward, term, trunc, info = env.step(f"{skill} {words[rng.integers(len(words))]}")
            trace.append((obs, reward, term, trunc, info))
            if term or trunc:
                break
        obs, info = env.reset()
    env.close()
    return trace


@pytest.mark.parametrize("env_id", IDS)
def test_rollouts_are_deterministic(env_id):
    a, b = rollout(env_id, 7), rollout(env_id, 7)
    assert data_equivalence(a, b)
    assert not data_equivalence(a, rollout(env_id, 8))


def test_expert_solves_an_episode_through_the_env():
    env = gym.make("VoTaBench/Unseen-v0")
    eid = env.unwrapped.episodes[5].id
    obs, info = env.reset(seed=0, options={"episode": eid})
    assert info["episode_id"] == eid and obs["step_index"] == 0 and obs["feedback"] == ""
    base = env.unwrapped
    plan = solve(base.backend.state, base.session.episode)
    for step in plan:
        obs, reward, term, trunc, info = env.step(step)
        assert info["step_success"], info
        assert not (term or trunc)
    obs, reward, term, trunc, info = env.step("done")
    assert term and not trunc and reward == 1.0
    assert info["success"] and info["is_success"] and info["end_reason"] == "done"
    met, total = info["goal_conditions"]
    assert met == total >= 1  # every goal condition holds
    assert info["L"] == len(plan) and info["step_index"] == len(plan) + 1
    with pytest.raises(RuntimeError, match="reset"):
        env.step("find apple")


def test_step_limit_truncates_and_raw_responses_work():
    env = gym.make("VoTaBench/Seen-v0")
    obs, _ = env.reset(seed=1)
    word = obs["object_list"][0]
    obs, _, term, trunc, info = env.step(f"Reasoning: look.\nAction: find\nObject: {word}")
    assert info["step"] == f"find {word}" and info["kind"] == "executed"
    for _ in range(24):
        obs, _, term, trunc, info = env.step(f"open {word}")
    assert trunc and not term and info["step_index"] == 25 and info["end_reason"] == "step_limit"
    met, total = info["goal_conditions"]
    assert 0 <= met < total and len(info["goal_failures"]) == total - met


def test_same_seed_and_episode_give_the_runner_world():
    env = gym.make("VoTaBench/Seen-v0")
    env.reset(seed=3, options={"episode": env.unwrapped.episodes[0].id})
    text_env = env.unwrapped.backend.describe()
    from votabench.backends.symbolic import SymbolicBackend

    b = SymbolicBackend()
    b.reset(env.unwrapped.episodes[0], 3)
    assert b.describe() == text_env


def test_unknown_episode_and_bad_mode_are_clear_errors():
    env = gym.make("VoTaBench/Seen-v0")
    with pytest.raises(ValueError, match="not in this env"):
        env.reset(options={"episode": "nope#0"})
    with pytest.raises(ValueError, match="observation must be one of"):
        gym.make("VoTaBench/Seen-v0", observation="smell")


def test_render_modes():
    env = gym.make("VoTaBench/Seen-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3
    env = gym.make("VoTaBench/Seen-v0", render_mode="ansi")
    env.reset(seed=0)
    assert isinstance(env.render(), str)


class StatelessBackend:
    """The symbolic backend seen only through the Backend contract: no ``state`` attribute."""

    name = "stateless"

    def __init__(self, rules: str = "reference", observation: str = "image") -> None:
        from votabench.backends.symbolic import SymbolicBackend

        self._inner = SymbolicBackend(rules=rules, observation=observation)

    def reset(self, episode, seed=0):
        return self._inner.reset(episode, seed)

    def step(self, skill_text):
        return self._inner.step(skill_text)

    def goal_satisfied(self):
        return self._inner.goal_satisfied()

    def describe(self):
        return self._inner.describe()

    def snapshot(self):
        return self._inner.snapshot()

    def restore(self, snap):
        self._inner.restore(snap)


@pytest.fixture
def stateless_backend():
    from votabench import registry

    registry.backends.register("stateless-test", StatelessBackend)
    yield "stateless-test"
    registry.backends._loaded.pop("stateless-test", None)


def test_rgb_render_of_a_backend_without_world_state(stateless_backend):
    # The Backend contract promises no world state: such a backend renders its own observation image.
    env = gym.make(
        "VoTaBench/Seen-v0", backend=stateless_backend, observation="image", render_mode="rgb_array"
    )
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and np.array_equal(frame, obs["image"])
    env = gym.make(
        "VoTaBench/Seen-v0", backend=stateless_backend, observation="text", render_mode="rgb_array"
    )
    env.reset(seed=0)
    with pytest.raises(ValueError, match="needs a world state or an image observation"):
        env.render()
