"""Built-in parts that let the collector run with no model: a noisy expert sampler and an oracle judge.

Both read the simulator's true state (``AgentInput.privileged`` / ``JudgeRequest.privileged``), so they
work with backends that expose one (the symbolic backend). Both declare ``privileged = True``: only such
policies and judges get the episode (its upstream plan included) and the true state.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from typing import Any

from pydantic import BaseModel, field_validator

from votabench import answer
from votabench.errors import VotabenchError
from votabench.policies.base import AgentInput, JudgePrivileged, JudgeRequest, PolicyOutput
from votabench.validate import validated
from votabench.vocab import PROMPT_SKILLS, stable_rng

ACTIONS = PROMPT_SKILLS  # the prompt's order: sampled steps draw from it, so the order is part of the data

# Reasoning templates, one family per skill. Wrong steps get the same wording as right ones on purpose:
# a preference learner must tell the pairs apart by content, not by style.
_REASONS: dict[str, tuple[str, ...]] = {
    "find": (
        "To make progress on the goal I need the {obj} within reach, so I will go and find it.",
        "The {obj} is needed next and I am not next to it yet, so I should locate it first.",
    ),
    "pick up": (
        "I am at the {obj} and it has to be moved for the task, so I will pick it up.",
        "The {obj} is within reach and my hands are free, so picking it up comes next.",
    ),
    "put down": (
        "I am holding the object where it should go, so I will put it down here.",
        "This is the place the held object belongs for the task, so I put it down now.",
    ),
    "open": (
        "The {obj} is closed and I need to get at what is inside, so I will open it.",
        "Opening the {obj} is required before anything can be placed in or taken out of it.",
    ),
    "close": (
        "The {obj} has to be closed for the next part of the task, so I will close it.",
        "I am done using the inside of the {obj}, so closing it is the next step.",
    ),
    "slice": (
        "The task needs pieces of the {obj}, and I hold something to cut with, so I will slice it.",
        "Slicing the {obj} now prepares it for the rest of the task.",
    ),
    "turn on": (
        "The {obj} has to be running for the task, so I will turn it on.",
        "Switching on the {obj} is what the goal needs at this point.",
    ),
    "turn off": (
        "The {obj} has done its job, so I will turn it off.",
        "Turning off the {obj} finishes using it for the task.",
    ),
    "done": (
        "All parts of the goal appear to be satisfied, so the task is finished.",
        "Nothing is left to do for the goal, so I will stop here.",
    ),
}


class BuiltinPartError(VotabenchError):
    """A built-in sampler or judge was used where the simulator's true state is not available."""


def _stable_rng(*parts: object) -> random.Random:
    # sha256, not hash(): the same draws in every process whatever PYTHONHASHSEED is.
    return stable_rng(*parts, sep="\x1f", byteorder="big")  # collected data depends on this exact seed


def _solve(state: Any, episode: Any) -> list[str] | None:
    """The expert's plan from ``state``, or None when it finds none (the goal became unreachable)."""
    from votabench.world.expert import solve  # lazy: the collector's CLI must stay light at import

    try:
        plan = solve(state, episode)
    except Exception:  # the expert signals an unsolvable state by raising; for the judge that is "no plan"
        return None
    return None if plan is None else list(plan)


class _PlanBook:
    """The expert's remaining plan at each history of an episode, continued along the plan it made.

    At a node reached by following the expert's plan its remaining plan is the parent's minus the step
    taken; only after a step off the plan (or a failed one) does the expert plan afresh from the state.
    This keeps the sampler and the judge on one consistent plan, and costs one ``solve`` per deviation.
    """

    def __init__(self, keep_episodes: int = 64) -> None:
        self._plans: dict[str, dict[tuple[str, ...], list[str] | None]] = {}  # episode id -> history -> plan
        self.keep_episodes = keep_episodes

    def clear(self, episode_id: str | None = None) -> None:
        if episode_id is None:
            self._plans.clear()
        else:
            self._plans.pop(episode_id, None)

    def plan(self, episode: Any, history: Sequence[Any], state: Any) -> list[str] | None:
        book = self._plans.get(episode.id)
        if book is None:
            while len(self._plans) >= self.keep_episodes:  # bound memory in a long run: oldest first
                del self._plans[next(iter(self._plans))]
            book = self._plans[episode.id] = {}
        steps = tuple(h.step for h in history)
        if steps in book:
            return book[steps]
        plan: list[str] | None = None
        if steps:
            parent = book.get(steps[:-1])
            last_ok = history[-1].feedback.startswith("success")
            if parent and parent[0] == steps[-1] and last_ok:
                plan = parent[1:]
        if plan is None:
            plan = _solve(state, episode)
        book[steps] = plan
        return plan


class _NoisyOptions(BaseModel):
    seed: int = 0
    noise: float = 0.4
    temperature: float = 0.8

    @field_validator("noise", mode="before")
    @classmethod
    def _noise(cls, v: Any) -> Any:
        number = isinstance(v, (int, float)) and not isinstance(v, bool)
        if not number or not 0.0 <= v <= 1.0:  # a string is refused too: no silent "0.5" -> 0.5 here
            raise ValueError(f"noise={v!r} must be a number in [0, 1]")
        return v


class NoisyExpertPolicy:
    """The expert's next step mixed with plausible wrong ones, each with templated reasoning; seeded.

    Each sample is wrong with probability ``min(1, noise * temperature / 0.8)``, so the default
    ``noise=0.4`` gives 40% wrong samples at the paper's temperature 0.8 and the pure expert at 0.
    Wrong steps are of the kinds a weak planner makes: repeating the last step, skipping ahead in the
    plan, the right skill on the wrong object, finding an unrelated object, a random step, or ``done``
    too early. Draws depend only on (seed, episode, history, temperature), never on process or order.
    """

    name = "noisy-expert"
    privileged = True

    def __init__(self, seed: int = 0, noise: float = 0.4, temperature: float = 0.8) -> None:
        o = validated(
            _NoisyOptions, ValueError, "noisy-expert: ", seed=seed, noise=noise, temperature=temperature
        )
        self.seed, self.noise, self.temperature = o.seed, o.noise, o.temperature
        self._book = _PlanBook()

    def reset(self, episodes: Sequence[Any]) -> None:
        for e in episodes:
            self._book.clear(e.id)

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        return [self.sample(inp, 1, self.temperature)[0] for inp in inputs]

    def sample(self, inp: AgentInput, k: int, temperature: float) -> list[PolicyOutput]:
        priv = inp.privileged
        if priv is None:  # the runner gives it only to classes that declare privileged = True
            raise BuiltinPartError(
                "noisy-expert got no privileged input (AgentInput.privileged), so it cannot read the true "
                "state: a policy that wraps it must declare privileged = True on its class"
            )
        if priv.state is None:
            raise BuiltinPartError(
                "noisy-expert needs the simulator's true state, which this backend does not expose; "
                "use the symbolic backend"
            )
        plan = self._book.plan(priv.episode, inp.history, priv.state) or []
        expert = plan[0] if plan else "done"
        history = [h.step for h in inp.history]
        rng = _stable_rng(self.seed, inp.episode.id, temperature, *history)
        p_wrong = min(1.0, self.noise * temperature / 0.8)
        words = tuple(inp.observation.object_words) or ("none",)
        out = []
        for i in range(k):
            if rng.random() < p_wrong:
                step, kind = self._wrong_step(rng, expert, plan, history, words)
            else:
                step, kind = expert, "expert"
            action, obj = answer.action_object(step)
            reasoning = rng.choice(_REASONS.get(action, _REASONS["find"])).format(obj=obj)
            out.append(
                PolicyOutput(step=step, raw=answer.format(step, reasoning), meta={"kind": kind, "sample": i})
            )
        return out

    @staticmethod
    def _wrong_step(
        rng: random.Random, expert: str, plan: list[str], history: list[str], words: tuple[str, ...]
    ) -> tuple[str, str]:
        exp_action, exp_obj = answer.action_object(expert)
        makers: list[tuple[str, Callable[[], str]]] = []
        if history and not answer.is_done(history[-1]) and history[-1]:
            makers.append(("repeat", lambda: history[-1]))
        if len(plan) > 1:
            makers.append(("skip-ahead", lambda: plan[rng.randrange(1, min(len(plan), 3))]))
        if exp_action != "done":
            makers.append(("wrong-object", lambda: f"{exp_action} {rng.choice(words)}"))
            makers.append(("premature-done", lambda: "done"))
        makers.append(("find-other", lambda: f"find {rng.choice(words)}"))
        makers.append(("random", lambda: f"{rng.choice(ACTIONS)} {rng.choice(words)}"))
        for _ in range(8):
            kind, make = rng.choice(makers)
            step = make()
            if step != expert:
                return step, kind
        # Every draw hit the expert step (a one-word scene): fall back to a different skill on it.
        others = [a for a in ACTIONS if a != exp_action]
        return f"{rng.choice(others)} {exp_obj}", "random"


def same_world(a: Any, b: Any) -> bool:
    """Equal worlds, ignoring step counters and feedback (``WorldState.key()`` where there is one)."""
    if a is None or b is None:
        return False
    ka, kb = getattr(a, "key", None), getattr(b, "key", None)
    if callable(ka) and callable(kb):
        return bool(ka() == kb())
    return bool(a == b)


def _after_step(state: Any, step: str) -> Any:
    """The world after ``step`` from a copy of ``state`` (the expert's step, for comparison)."""
    from votabench.world.skills import execute

    s = state.copy()
    execute(s, step)
    return s


class OracleJudge:
    """Goal progress measured by the expert on the true state: its remaining plan before vs after the step.

    Scores on the paper's 1-5 scale, in this order:

    * 2 when the step changed nothing (it failed, or repeats what is already so: redundant);
    * 5 when it is the expert's own next step, or it shortens the expert's remaining plan (progress);
    * 4 when it is worded differently but leads to the very state the expert's step leads to
      (``put down pan`` while holding the tomato: the skill ignores the name), so the search prefers
      the expert's wording where both reach one state;
    * 2 when the remaining plan is as long as before (no progress);
    * 1 when the plan got longer or the goal became unreachable (the step moved away from the goal).

    "Before" is the plan the expert is following at that node (see :class:`_PlanBook`), so a step on
    the expert's path always counts as progress even where a fresh plan would be ordered differently.
    With tau = 3.75 and alpha = 0.5 only executed progress steps are expanded. A privileged judge: it
    reads the episode and the true states around the step (``JudgeRequest.privileged``).
    """

    name = "oracle"
    privileged = True

    def __init__(
        self,
        progress: float = 5.0,
        equivalent: float = 4.0,
        redundant: float = 2.0,
        regress: float = 1.0,
    ) -> None:
        self.progress, self.equivalent = float(progress), float(equivalent)
        self.redundant, self.regress = float(redundant), float(regress)
        self._book = _PlanBook()

    def reset(self, episodes: Sequence[Any]) -> None:
        for e in episodes:
            self._book.clear(e.id)

    def score(self, requests: Sequence[JudgeRequest]) -> list[float | None]:
        return [self._score_one(r) for r in requests]

    def _score_one(self, req: JudgeRequest) -> float:
        t = req.privileged
        if not isinstance(t, JudgePrivileged) or t.before is None or t.after is None:
            raise BuiltinPartError(
                "the oracle judge needs the true states around the step (JudgeRequest.privileged); "
                "use it through the tree-search collector with the symbolic backend"
            )
        if same_world(t.after, t.before):
            return self.redundant
        plan = self._book.plan(t.episode, req.history, t.before)
        if plan and " ".join(req.step.split()) == plan[0]:
            return self.progress
        if plan and same_world(t.after, _after_step(t.before, plan[0])):
            return self.equivalent
        after = _solve(t.after, t.episode)
        if after is None:
            return self.regress
        if plan is None or len(after) < len(plan):
            return self.progress
        return self.redundant if len(after) == len(plan) else self.regress
