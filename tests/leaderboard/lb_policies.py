"""Policies of the leaderboard tests, as a user writes them (``--policy lb_policies:Name``; pytest puts
this folder on sys.path)."""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import Any

from votabench.policies.base import AgentInput, PolicyOutput

ANSWER = "Reasoning: the goal needs it.\nAction: find\nObject: {obj}"


class PeekingPlanner:
    """Replays the upstream plan it is handed: privileged (``privileged = True``), user code."""

    privileged = True

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        out = []
        for i in inputs:
            assert i.privileged is not None
            plan, n = i.privileged.episode.expert_plan, len(i.history)
            out.append(PolicyOutput(step=plan[n] if n < len(plan) else "done"))
        return out


def flaky(episode_id: str, every: int) -> bool:
    """The episodes on which :class:`FlakyServer` fails (about one in ``every``, fixed by the id)."""
    return zlib.crc32(episode_id.encode()) % every == 0


class FlakyServer:
    """A planner behind a server that fails for some episodes: those end on an infrastructure error
    (``infra=True``, as the HTTP policies report a dead server), the others find the first object and
    say done."""

    def __init__(self, every: int = 10) -> None:
        self.every = int(every)

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        out = []
        for i in inputs:
            if flaky(i.episode.id, self.every):
                out.append(PolicyOutput(step="", error="HTTP 503 after 3 retries", infra=True))
            elif i.history:
                out.append(PolicyOutput(step="done"))
            else:
                out.append(PolicyOutput(step=f"find {i.observation.object_words[0]}"))
        return out


class EmptyBrackets:
    """A model that answers ``Action: []`` on the second output of every other episode (the reference's
    parser raises on it), and otherwise finds objects, then says done."""

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        out = []
        for i in inputs:
            n, words = len(i.history), i.observation.object_words
            if n == 1 and zlib.crc32(i.episode.id.encode()) % 2:
                out.append(PolicyOutput(step="", raw="Reasoning: unsure.\nAction: []\nObject: []"))
            elif n < 3:
                out.append(PolicyOutput(step="", raw=ANSWER.format(obj=words[n % len(words)])))
            else:
                out.append(PolicyOutput(step="done"))
        return out
