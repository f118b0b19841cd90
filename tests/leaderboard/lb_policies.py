"""Policies of the leaderboard tests, as a user writes them (``--policy lb_policies:Name``; pytest puts
this folder on sys.path)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from votabench.policies.base import AgentInput, PolicyOutput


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
