"""Policies as a user would write them in their own module, loaded with ``--policy userpolicies:Name``.

Also the misbehaving policies of the robustness tests: they misbehave on purpose, each in one way.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any, ClassVar

from votabench.policies.base import AgentInput, PolicyOutput


class FindFirstObject:
    """Finds the first object of the Object List, then says done. Takes any keyword options."""

    name = "find-first"

    def __init__(self, **options: Any) -> None:
        self.options = options

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        return [
            PolicyOutput(step=f"find {i.observation.object_words[0]}" if not i.history else "done")
            for i in inputs
        ]


class SlowReplay:
    """Replays the upstream plan with a small delay per call, so that a test can interrupt a run.

    Privileged, as every replaying policy must be: only privileged policies get the plan."""

    name = "slow-replay"
    privileged = True

    def __init__(self, delay: float = 0.02) -> None:
        self.delay = float(delay)

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        time.sleep(self.delay)
        out = []
        for i in inputs:
            assert i.privileged is not None
            plan, n = i.privileged.episode.expert_plan, len(i.history)
            out.append(PolicyOutput(step=plan[n] if n < len(plan) else "done"))
        return out


class RaiseEvery7th:
    """Replays the upstream plan but raises on every 7th call of ``act``."""

    name = "raise-every-7th"
    privileged = True

    def __init__(self) -> None:
        self.calls = 0

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        self.calls += 1
        if self.calls % 7 == 0:
            raise RuntimeError(f"flaky policy: call {self.calls} failed")
        return SlowReplay(0).act(inputs)


class Garbage:
    """Answers with the wrong things: None, numbers, a wrong count, a dict, unparsable text."""

    name = "garbage"

    def __init__(self) -> None:
        self.calls = 0

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> Any:
        self.calls += 1
        kind = self.calls % 5
        if kind == 0:
            return None  # not a list at all
        if kind == 1:
            return [None] * len(inputs)  # elements of the wrong type
        if kind == 2:
            return [PolicyOutput(step="x")] * (len(inputs) + 1)  # a wrong count
        if kind == 3:
            return [42 for _ in inputs]
        return ["\x00\ufffd Reasoning: ??? Action: Object:" for _ in inputs]  # unparsable text


class HangOn:
    """Replays the plan, but hangs forever (until released) when asked about episode ``episode``."""

    name = "hang"
    privileged = True
    release = threading.Event()

    def __init__(self, episode: str) -> None:
        self.episode = episode

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        if any(i.episode.id == self.episode and len(i.history) == 2 for i in inputs):
            self.release.wait()
        return SlowReplay(0).act(inputs)


class DieOn:
    """Replays the plan, but kills its whole process (as a segfault would) when it meets ``episode``."""

    name = "die"
    privileged = True

    def __init__(self, episode: str) -> None:
        self.episode = episode

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        if any(i.episode.id == self.episode for i in inputs):
            import os

            os._exit(3)
        return SlowReplay(0).act(inputs)


class SeesImages:
    """Records what kind of image each observation carried, then says done."""

    name = "sees-images"
    seen: ClassVar[list] = []

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        for i in inputs:
            type(self).seen.append((i.observation.image.size, i.observation.visible_text))
        return [PolicyOutput(step="done") for _ in inputs]


def _nested(depth: int) -> dict:
    root: dict = {}
    node = root
    for _ in range(depth):
        node["next"] = {}
        node = node["next"]
    return root


class OddMeta:
    """Replays the plan, attaching what careless policies and servers hand over: a numpy scalar and array,
    lone surrogates (a server's ``id``, the raw text) and a ``usage`` nested 300 deep."""

    name = "odd-meta"
    privileged = True  # it replays the plan

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        import numpy as np

        out = SlowReplay(0).act(inputs)
        for o in out:
            o.raw = f"Reasoning: \udcff\ud800 Action: {o.step}"
            o.meta = {
                "logprob": np.float32(-1.5),
                "token_ids": np.arange(3, dtype=np.int64),
                "id": "cmpl-\ud800",
                "usage": _nested(300),
            }
        return out
