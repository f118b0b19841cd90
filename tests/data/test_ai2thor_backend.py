"""The AI2-THOR backend cannot run here (no ai2thor build, no display, no ALFRED traj_data): it must
say exactly what is missing instead of failing obscurely."""

from __future__ import annotations

import importlib.util
import json

import pytest

from votabench.backends.ai2thor import (
    ALFRED_DATA_ENV,
    AI2ThorBackend,
    AI2ThorUnavailableError,
    traj_data_path,
)
from votabench.backends.base import Backend
from votabench.data import load_episodes
from votabench.registry import backends


@pytest.fixture
def episode():
    return load_episodes("seen")[0]


def test_is_registered_and_implements_the_protocol():
    assert backends.get("ai2thor") is AI2ThorBackend
    assert isinstance(AI2ThorBackend(), Backend)  # constructing starts nothing


def test_missing_traj_data_root_names_the_env_var(episode, monkeypatch):
    monkeypatch.delenv(ALFRED_DATA_ENV, raising=False)
    with pytest.raises(AI2ThorUnavailableError) as e:
        AI2ThorBackend().reset(episode)
    assert ALFRED_DATA_ENV in str(e.value) and "json_2.1.0" in str(e.value)


def test_missing_traj_data_file_names_the_expected_path(episode, tmp_path):
    with pytest.raises(AI2ThorUnavailableError) as e:
        AI2ThorBackend(alfred_data=tmp_path).reset(episode)
    expected = tmp_path / "valid_seen" / episode.task / "traj_data.json"
    assert str(expected) in str(e.value) and episode.id in str(e.value)


def test_malformed_traj_data_is_named(episode, tmp_path):
    p = traj_data_path(episode, tmp_path)
    p.parent.mkdir(parents=True)
    p.write_text(json.dumps({"scene": {"object_poses": []}}))
    with pytest.raises(
        AI2ThorUnavailableError, match="expected a 'scene' with 'object_poses' and 'init_action'"
    ):
        AI2ThorBackend(alfred_data=tmp_path).reset(episode)


@pytest.mark.skipif(importlib.util.find_spec("ai2thor") is not None, reason="ai2thor is installed here")
def test_without_ai2thor_the_error_names_the_thor_extra(episode, tmp_path):
    p = traj_data_path(episode, tmp_path)
    p.parent.mkdir(parents=True)
    p.write_text(json.dumps({"scene": {"object_poses": [], "init_action": {"action": "TeleportFull"}}}))
    with pytest.raises(AI2ThorUnavailableError) as e:
        AI2ThorBackend(alfred_data=tmp_path).reset(episode)
    assert "votabench[thor]" in str(e.value) and "ai2thor==2.1.0" in str(e.value)


def test_step_before_reset_is_a_clear_error():
    with pytest.raises(RuntimeError, match="before reset"):
        AI2ThorBackend().step("find apple")


def test_bad_observation_mode():
    with pytest.raises(ValueError, match="observation must be"):
        AI2ThorBackend(observation="video")


class _Event:
    def __init__(self, metadata):
        self.metadata, self.frame = metadata, None


class _FakeController:
    """Just enough of AI2-THOR's answers for the typed StepResult mapping: one faucet, no sink basin."""

    def __init__(self):
        faucet = {
            "objectId": "Faucet|+01.00|+01.00|+01.00",
            "objectType": "Faucet",
            "name": "Faucet_1",
            "toggleable": True,
            "position": {"x": 1.0, "y": 1.0, "z": 1.0},
            "distance": 0.5,
            "visible": True,
        }
        self.last_event = _Event({"objects": [faucet], "inventoryObjects": [], "lastActionSuccess": True})

    def step(self, action):
        return self.last_event


def test_step_results_are_typed_outcomes(episode):
    from votabench.backends.ai2thor import _Episode
    from votabench.backends.base import GoalReport

    be = AI2ThorBackend(controller=_FakeController(), observation="none")
    be._ep = _Episode(episode=episode, object_words=("faucet",))  # as reset() leaves it
    r = be.step("jump")
    assert r.outcome == "invalid" and r.raised and "Unsupported step" in r.message and r.category is None
    assert r.observation.feedback == ""  # the session builds the feedback
    r = be.step("turn on the faucet")  # no sink basin in view: ALFRED raises
    assert r.outcome == "raised" and r.message == "No closest SinkBasin found!"
    r = be.step("put down the apple")  # nothing found first, nothing held: a failed drop
    assert r.outcome == "failed" and r.message == "Robot is not holding any object" and not r.dropped
    report = be.goal_report()
    assert isinstance(report, GoalReport) and report.satisfied == be.goal_satisfied() is False
    assert report.failures
