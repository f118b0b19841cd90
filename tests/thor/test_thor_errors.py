"""Without ai2thor, a display or ALFRED's traj_data the AI2-THOR backend must say exactly what is
missing instead of failing obscurely (and before it starts any simulator)."""

from __future__ import annotations

import importlib.util
import json

import pytest
from votabench_thor import ALFRED_DATA_ENV, AI2ThorBackend, AI2ThorUnavailableError, traj_data_path

from votabench.backends.base import Backend
from votabench.data import load_episodes


@pytest.fixture
def episode():
    return load_episodes("seen")[0]


def _refuse_to_start():
    raise AssertionError("the controller was started although the episode's data is missing")


def test_implements_the_protocol_and_constructing_starts_nothing():
    backend = AI2ThorBackend(controller_factory=_refuse_to_start)
    assert isinstance(backend, Backend) and not backend.session.started


def test_missing_traj_data_root_names_the_env_var(episode, monkeypatch):
    monkeypatch.delenv(ALFRED_DATA_ENV, raising=False)
    with pytest.raises(AI2ThorUnavailableError) as e:
        AI2ThorBackend(controller_factory=_refuse_to_start).reset(episode)
    assert ALFRED_DATA_ENV in str(e.value) and "json_2.1.0" in str(e.value)


def test_the_env_var_gives_the_root(episode, tmp_path, monkeypatch):
    monkeypatch.setenv(ALFRED_DATA_ENV, str(tmp_path))
    with pytest.raises(AI2ThorUnavailableError, match="missing traj_data") as e:
        AI2ThorBackend(controller_factory=_refuse_to_start).reset(episode)
    assert str(tmp_path) in str(e.value)


def test_missing_traj_data_file_names_the_expected_path(episode, tmp_path):
    with pytest.raises(AI2ThorUnavailableError) as e:
        AI2ThorBackend(alfred_data=tmp_path, controller_factory=_refuse_to_start).reset(episode)
    expected = tmp_path / "valid_seen" / episode.task / "traj_data.json"
    assert str(expected) in str(e.value) and episode.id in str(e.value)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (
            json.dumps({"scene": {"object_poses": []}}),
            "expected a 'scene' with 'object_poses' and 'init_action'",
        ),
        (
            json.dumps({"scene": {"object_poses": [], "init_action": "TeleportFull"}}),
            "must be an action object",
        ),
        ("{not json", "not valid JSON"),
        ([1, 2], "expected a 'scene'"),
    ],
)
def test_malformed_traj_data_is_named(episode, tmp_path, content, match):
    p = traj_data_path(episode, tmp_path)
    p.parent.mkdir(parents=True)
    p.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(AI2ThorUnavailableError, match=match) as e:
        AI2ThorBackend(alfred_data=tmp_path, controller_factory=_refuse_to_start).reset(episode)
    assert str(p) in str(e.value)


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
        AI2ThorBackend(controller_factory=_refuse_to_start).step("find apple")


def test_bad_observation_mode():
    with pytest.raises(ValueError, match="observation='video': choose one of text, image, both, none"):
        AI2ThorBackend(observation="video")


def test_bad_rules_are_named():
    with pytest.raises(ValueError, match="unknown rules preset 'strictest'"):
        AI2ThorBackend(rules="strictest")
