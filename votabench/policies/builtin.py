"""Built-in policies: ``expert`` (oracle planner), ``replay`` (upstream plans), ``random``, ``scripted``.

All are batch-first like every policy: ``act`` gets the inputs of all active lanes and answers each.
They keep per-episode state keyed by episode id, so lanes and ordering never change their answers.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from typing import Any, Literal

from pydantic import BaseModel, field_validator

from votabench.policies.base import AgentInput, EpisodeView, PolicyOutput
from votabench.validate import validated
from votabench.vocab import DONE, SKILLS, seed_hash


class _ExpertOptions(BaseModel):
    replan: Literal["on_failure", "always"] = "on_failure"


class _RandomOptions(BaseModel):
    seed: int = 0
    p_done: float = 0.04

    @field_validator("p_done")
    @classmethod
    def _probability(cls, v: float) -> float:
        if not 0.0 <= v <= 1.0:
            raise ValueError("p_done must be in [0, 1]")
        return v


class ExpertPolicy:
    """Plans from the simulator's true state with :func:`votabench.world.expert.solve`; re-plans after a
    failure.

    Privileged: needs the true state and the episode's goal (``AgentInput.privileged``). Says ``done``
    when its plan is used up, or when no plan exists (recorded in ``meta``).
    """

    name = "expert"
    privileged = True

    def __init__(self, replan: str = "on_failure") -> None:
        self.replan = validated(_ExpertOptions, ValueError, replan=replan).replan
        self._plans: dict[str, tuple[int, list[str]]] = {}  # episode id -> (history length, remaining plan)

    def reset(self, episodes: Sequence[EpisodeView]) -> None:
        for e in episodes:
            self._plans.pop(e.id, None)

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        return [self._act_one(inp) for inp in inputs]

    def _act_one(self, inp: AgentInput) -> PolicyOutput:
        priv = inp.privileged
        if priv is None or priv.state is None:
            return PolicyOutput(step="", error="the expert needs the backend's true state (privileged input)")
        eid, n = inp.episode.id, len(inp.history)
        cached = self._plans.get(eid)
        last_ok = not inp.history or inp.history[-1].feedback.startswith("success")
        meta: dict[str, Any] = {}
        if cached is None or cached[0] != n or not last_ok or self.replan == "always":
            from votabench.world.expert import ExpertError, solve

            try:
                plan = solve(priv.state, priv.episode)
            except ExpertError as e:  # no plan from here: stop rather than wander
                self._plans[eid] = (n + 1, [])
                return PolicyOutput(step=DONE, meta={"replanned": True, "no_plan": str(e)})
            meta["replanned"] = True
            cached = (n, list(plan))
        plan = cached[1]
        if not plan:
            self._plans[eid] = (n + 1, [])
            return PolicyOutput(step=DONE, meta=meta)
        self._plans[eid] = (n + 1, plan[1:])
        return PolicyOutput(step=plan[0], meta=meta)


class ReplayPolicy:
    """Replays each episode's upstream expert plan, then says ``done``. Privileged: the plan comes in
    ``AgentInput.privileged.episode`` (any backend: it needs no true state)."""

    name = "replay"
    privileged = True

    def reset(self, episodes: Sequence[EpisodeView]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        out = []
        for inp in inputs:
            if inp.privileged is None:
                out.append(
                    PolicyOutput(step="", error="replay needs the episode's upstream plan (privileged input)")
                )
                continue
            plan, i = inp.privileged.episode.expert_plan, len(inp.history)
            if not plan:
                out.append(PolicyOutput(step=DONE, meta={"no_upstream_plan": True}))
            else:
                out.append(PolicyOutput(step=plan[i] if i < len(plan) else DONE))
        return out


class RandomPolicy:
    """Random skills over the episode's Object List; ``done`` with probability ``p_done``.

    Seeded per (seed, episode id), so an episode gets the same steps whatever lane or order it runs in.
    """

    name = "random"

    def __init__(self, seed: int = 0, p_done: float = 0.04) -> None:
        o = validated(_RandomOptions, ValueError, seed=seed, p_done=p_done)
        self.seed, self.p_done = o.seed, o.p_done
        self._rngs: dict[str, random.Random] = {}

    def reset(self, episodes: Sequence[EpisodeView]) -> None:
        for e in episodes:
            self._rngs[e.id] = random.Random(seed_hash(self.seed, e.id))

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        out = []
        for inp in inputs:
            rng = self._rngs.setdefault(inp.episode.id, random.Random(seed_hash(self.seed, inp.episode.id)))
            words = inp.observation.object_words
            if not words or rng.random() < self.p_done:
                out.append(PolicyOutput(step=DONE))
            else:
                out.append(PolicyOutput(step=f"{rng.choice(SKILLS)} {rng.choice(words)}"))
        return out


def _as_list(value: str | Sequence[str] | None) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):  # from the command line: "find apple; pick up apple"
        return [s.strip() for s in value.split(";") if s.strip()]
    return list(value)


class ScriptedPolicy:
    """Fixed outputs, for tests and demos: ``steps`` (skill texts) or ``responses`` (raw model responses).

    ``by_episode`` maps an episode id to its own list. After the list ends it says ``done``.
    On the command line: ``--policy-arg steps="find apple; pick up apple"``.
    """

    name = "scripted"

    def __init__(
        self,
        steps: str | Sequence[str] | None = None,
        responses: str | Sequence[str] | None = None,
        by_episode: dict[str, Sequence[str]] | None = None,
    ) -> None:
        if steps is not None and responses is not None:
            raise ValueError("give steps or responses, not both")
        self.raw = responses is not None
        self.default = _as_list(responses if self.raw else steps)
        self.by_episode = {k: list(v) for k, v in (by_episode or {}).items()}

    def reset(self, episodes: Sequence[EpisodeView]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        out = []
        for inp in inputs:
            script = self.by_episode.get(inp.episode.id, self.default)
            i = len(inp.history)
            text = script[i] if i < len(script) else DONE
            out.append(
                PolicyOutput(step="", raw=text) if self.raw and text != DONE else PolicyOutput(step=text)
            )
        return out
