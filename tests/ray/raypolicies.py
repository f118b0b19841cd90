"""Policies for the Ray tests, imported by the actors (the test module puts this folder on their path)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from votabench.policies.base import AgentInput, PolicyOutput


def _plan(i: AgentInput) -> list[str]:
    """The upstream plan, which the runner hands only to privileged policies (these are)."""
    return list(i.privileged.episode.expert_plan)


class ClosingReplay:
    """Replays the upstream plan; ``close()`` leaves ``MARKER.<pid>`` (a test sees which replicas closed)."""

    name = "closing-replay"
    privileged = True  # it reads the plan

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def reset(self, episodes: Sequence[Any]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        out = []
        for i in inputs:
            plan, n = _plan(i), len(i.history)
            out.append(PolicyOutput(step=plan[n] if n < len(plan) else "done"))
        return out

    def close(self) -> None:
        Path(f"{self.marker}.{os.getpid()}").touch()
