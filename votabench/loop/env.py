"""The gymnasium face of VoTa-Bench: ``gymnasium.make("VoTaBench/Seen-v0")``.

The env is a thin layer over a backend and :class:`votabench.loop.session.EpisodeSession` (the loop rules
live there, not here). An action is a skill text (``"find apple"``) or a raw model response
(``"Reasoning: ... Action: find Object: apple"``). Ids are versioned: a change of meaning bumps ``-v0``.

Only :func:`register_envs` runs at ``import votabench``; it imports nothing but gymnasium's registry.
"""

from __future__ import annotations

import string
from collections.abc import Mapping
from numbers import Integral
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from votabench.vocab import DEFAULT_OBSERVATION, OBSERVATION_MODES

if TYPE_CHECKING:  # the session and the backends load with the env, not at ``import votabench``
    from votabench.backends.base import Backend, Observation
    from votabench.loop.session import EpisodeSession

ENV_IDS: dict[str, str] = {
    "VoTaBench/Seen-v0": "seen",
    "VoTaBench/Unseen-v0": "unseen",
    "VoTaBench/Train-v0": "train",
}
_SAMPLE_CHARSET = string.ascii_letters + string.digits + string.punctuation + " \n"


class FreeText(spaces.Text):
    """A Text space that contains any string within its length bounds (instructions are human-written and
    may hold any character); it samples from printable ASCII."""

    def __init__(self, max_length: int, *, min_length: int = 0) -> None:
        super().__init__(max_length=max_length, min_length=min_length, charset=_SAMPLE_CHARSET)

    def contains(self, x: Any) -> bool:
        return isinstance(x, str) and self.min_length <= len(x) <= self.max_length

    def __repr__(self) -> str:
        return f"FreeText({self.min_length}, {self.max_length})"


class VoTaBenchEnv(gym.Env[dict[str, Any], str]):
    """One VoTa-Bench episode per ``reset``.

    Observation (a ``Dict``): ``instruction``, ``feedback`` (of the last step; ``""`` at reset),
    ``object_list`` (the prompt's Object List), ``step_index``, plus ``visible`` (text of what is
    visible; modes ``text``/``both``) and ``image`` (uint8 HxWx3 schematic; modes ``image``/``both``).

    ``reset(seed=s, options={"episode": id})`` picks the episode (else one is drawn from the split with
    the env's RNG); the layout seed is ``s`` (or ``options["layout_seed"]``), so an env episode equals the
    runner's episode with the same seed. The episode ends on an output containing ``done``
    (``terminated``) or after 25 outputs (``truncated``). ``reward`` is 1.0 on the final step of a
    successful episode, else 0.0.

    ``info``: ``episode_id``, ``step_index``, ``step`` (the parsed skill text), ``kind``
    (executed / done / invalid), ``step_success``, ``message``, ``feedback``, ``L``, and ``success``
    (the goal check on the final state; False before the end). At the end also ``is_success``,
    ``end_reason``, ``goal_failures`` and ``goal_conditions`` (``(met, total)``: GC's counts).
    """

    # A class-level value is gymnasium's documented use of ``metadata``, but its Env annotates it as an
    # instance attribute, which mypy forbids a ClassVar to override.
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array", "ansi"], "render_fps": 2}  # type: ignore[misc]

    def __init__(
        self,
        split: str = "seen",
        backend: str = "symbolic",
        rules: str = "reference",
        observation: str = DEFAULT_OBSERVATION,
        render_mode: str | None = None,
        episodes: list[str] | None = None,
        types: list[str] | None = None,
    ) -> None:
        from votabench.data import load_episodes
        from votabench.registry import backends

        if observation not in OBSERVATION_MODES:
            raise ValueError(
                f"observation must be one of {', '.join(OBSERVATION_MODES)}, not {observation!r}"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None")
        self.split, self.rules, self.observation_mode, self.render_mode = (
            split,
            rules,
            observation,
            render_mode,
        )
        self.episodes = load_episodes(split, ids=episodes, types=types)
        if not self.episodes:
            raise ValueError(f"no episodes selected from split {split!r}")
        self._index = {e.id: e for e in self.episodes}
        self.backend: Backend = backends.create(backend, rules=rules, observation=observation)
        self.session: EpisodeSession | None = None
        self._last_step = ""

        obs_spaces: dict[str, spaces.Space[Any]] = {
            "instruction": FreeText(2048),
            "feedback": FreeText(1024),
            "object_list": spaces.Sequence(FreeText(64, min_length=1)),
            "step_index": spaces.Discrete(64),
        }
        if observation in ("text", "both"):
            obs_spaces["visible"] = FreeText(1 << 16)
        if observation in ("image", "both"):
            obs_spaces["image"] = spaces.Box(0, 255, self._image_shape(), np.uint8)
        self._obs_keys = frozenset(obs_spaces)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = FreeText(4096)

    def _image_shape(self) -> tuple[int, int, int]:
        # The renderer decides the size; ask it once with the first episode's start.
        obs = self.backend.reset(self.episodes[0], 0)
        if obs.image is None:
            raise ValueError(f"backend {self.backend.name!r} gives no image observation")
        arr = np.asarray(obs.image.convert("RGB"))
        return (int(arr.shape[0]), int(arr.shape[1]), 3)

    # ------------------------------------------------------------------------------------ gymnasium
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        from votabench.loop.session import EpisodeSession

        if options is None:
            options = {}
        if not isinstance(options, Mapping):
            raise TypeError(
                f"reset(options=...) takes a dict such as {{'episode': id}}, not {type(options).__name__}"
            )
        unknown = sorted(set(options) - {"episode", "layout_seed"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; the options are: episode, layout_seed")
        eid = options.get("episode")
        if eid is not None:
            if eid not in self._index:
                raise ValueError(f"episode {eid!r} is not in this env's episodes (split {self.split!r})")
            episode = self._index[eid]
        else:
            episode = self.episodes[int(self.np_random.integers(len(self.episodes)))]
        layout_seed = options.get("layout_seed", seed)
        if layout_seed is None:
            layout_seed = int(self.np_random.integers(2**31 - 1))
        elif isinstance(layout_seed, bool) or not isinstance(layout_seed, Integral) or layout_seed < 0:
            raise ValueError(f"layout_seed must be an integer >= 0, not {layout_seed!r}")
        self.session = EpisodeSession(self.backend, episode, seed=int(layout_seed), rules=self.rules)
        obs = self.session.reset()
        self._last_step = ""
        info = {"episode_id": episode.id, "step_index": 0, "layout_seed": int(layout_seed), "success": False}
        return self._obs(obs), info

    def step(self, action: str) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if self.session is None or self.session.finished:
            raise RuntimeError("the episode has ended; call reset()")
        res = self.session.step(action)
        rec = res.record
        self._last_step = rec.step
        s = self.session
        info: dict[str, Any] = {
            "episode_id": s.episode.id,
            "step_index": s.n_outputs,
            "step": rec.step,
            "kind": rec.kind,
            "step_success": rec.success,
            "message": rec.message,
            "feedback": rec.feedback,
            "L": s.L,
            "success": s.success if s.finished else False,
        }
        terminated = truncated = False
        reward = 0.0
        if s.finished:
            terminated = s.end_reason != "step_limit"
            truncated = not terminated
            reward = 1.0 if s.success else 0.0
            ep = s.record()
            info.update(
                is_success=s.success,
                end_reason=s.end_reason,
                goal_failures=ep.goal_failures,
                goal_conditions=(ep.goal_conditions_met, ep.goal_conditions_total),
            )
        return self._obs(res.observation), reward, terminated, truncated, info

    def render(self) -> Any:
        if self.render_mode is None or self.session is None:
            return None
        if self.render_mode == "ansi":
            obs = self.session.observation
            return f"{self.backend.describe()}\n{self._last_step}: {obs.feedback if obs else ''}\n"
        from votabench.world.render import render_observation
        from votabench.world.state import WorldState

        # The schematic needs the true world state, which only the symbolic backend has (the Backend
        # contract does not promise one); any other backend renders its own observation image.
        state = getattr(self.backend, "state", None)
        if isinstance(state, WorldState):
            img = render_observation(state, self._last_step)
        elif self.session.observation is not None and self.session.observation.image is not None:
            img = self.session.observation.image
        else:
            raise ValueError(
                f"render_mode 'rgb_array' needs a world state or an image observation; backend "
                f"{self.backend.name!r} gives neither here (use observation='image' or 'both')"
            )
        return np.asarray(img.convert("RGB"), dtype=np.uint8)

    def close(self) -> None:
        close = getattr(self.backend, "close", None)
        if callable(close):
            close()

    # -------------------------------------------------------------------------------------- helpers
    def _obs(self, obs: Observation) -> dict[str, Any]:
        out: dict[str, Any] = {
            "instruction": obs.instruction,
            "feedback": obs.feedback,
            "object_list": tuple(obs.object_words),
            "step_index": int(obs.step_index),
        }
        if "visible" in self._obs_keys:
            out["visible"] = obs.visible_text or ""
        if "image" in self._obs_keys:
            if obs.image is None:
                raise ValueError(f"backend {self.backend.name!r} gave no image for observation mode 'image'")
            out["image"] = np.asarray(obs.image.convert("RGB"), dtype=np.uint8).copy()
        return out


def register_envs() -> None:
    """Register the VoTa-Bench ids with gymnasium (idempotent; loads nothing but the registry)."""
    from gymnasium.envs.registration import register, registry

    for env_id, split in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point="votabench.loop.env:VoTaBenchEnv", kwargs={"split": split})
