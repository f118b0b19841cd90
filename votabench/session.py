"""The reference evaluator's loop rules, in one place: the env and the runner both drive episodes with it.

Rules (SEMANTICS.md §B.3-B.5), per planner output:

1. Every output counts toward the limit of ``MAX_OUTPUTS`` (25), ``done`` and invalid ones included.
2. An output whose step text contains the substring ``done`` ends the episode and is not executed.
3. Any other output is executed by the backend. Its feedback is ``"success "`` or
   ``"failed because <message>"``. An invalid output (empty or unsupported text, an unparsable
   response, a policy error) is one the reference evaluator's executor raised on: the prompt then shows
   the previous step's feedback again (``rules.exception_feedback="stale"``).
   On the very first output the reference's exception escapes and the episode is dropped from the SR
   denominator. votabench ends the episode there too, but keeps it as a failure
   (``end_reason="first_step_invalid"``); under ``rules.first_step_exception="drop"`` the record also
   says ``dropped_by_reference`` so the reference's denominator can be recomputed.
4. L is the number of executed or attempted non-``done`` outputs (invalid ones included).
5. Success is the goal check on the final state, once, after ``done`` or the limit.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from votabench.policies.base import HistoryItem, PolicyOutput
from votabench.records import EndReason, EpisodeRecord, ErrorKind, StepKind, StepRecord
from votabench.world.rules import Rules

if TYPE_CHECKING:
    from votabench.backends.base import Backend, Observation
    from votabench.data.models import Episode

MAX_OUTPUTS = 25


def _parse_raw(text: str, object_words: tuple[str, ...]) -> tuple[str, str | None]:
    """The step text of a raw model response, with the parser's error (None when it parsed)."""
    from votabench.policies.parsing import parse_response

    parsed = parse_response(text, object_words)
    return parsed.step, parsed.error


def looks_like_response(text: str) -> bool:
    """A raw planner response (``Reasoning: … Action: … Object: …``) rather than a bare skill text."""
    return "action:" in text.lower()


@dataclass
class SessionStep:
    """The outcome of one planner output."""

    record: StepRecord
    observation: Observation
    finished: bool


@dataclass
class EpisodeSession:
    """Drives one episode on a backend under the reference loop rules; produces its EpisodeRecord."""

    backend: Backend
    episode: Episode
    seed: int = 0
    rules: str | Rules | None = "reference"
    max_outputs: int = MAX_OUTPUTS
    rule_set: Rules = field(init=False)
    steps: list[StepRecord] = field(init=False, default_factory=list)
    history: list[HistoryItem] = field(init=False, default_factory=list)
    observation: Observation | None = field(init=False, default=None)
    end_reason: EndReason | None = field(init=False, default=None)
    error: str | None = field(init=False, default=None)
    error_kind: ErrorKind | None = field(init=False, default=None)
    env_s: float = field(init=False, default=0.0)
    _success: bool | None = field(init=False, default=None)
    _goal_failures: list[str] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        self.rule_set = Rules.resolve(self.rules)

    # ------------------------------------------------------------------------------------------ state
    @property
    def n_outputs(self) -> int:
        return len(self.steps)

    @property
    def L(self) -> int:
        """The L of PL: executed non-``done`` outputs (or every output, under ``pl_length="outputs"``)."""
        if self.rule_set.pl_length == "outputs":
            return self.n_outputs
        return sum(s.counted for s in self.steps)

    @property
    def n_invalid(self) -> int:
        return sum(s.kind == "invalid" for s in self.steps)

    @property
    def finished(self) -> bool:
        return self.end_reason is not None

    @property
    def object_words(self) -> tuple[str, ...]:
        return self.observation.object_words if self.observation is not None else ()

    # ------------------------------------------------------------------------------------------- loop
    def reset(self) -> Observation:
        t0 = time.perf_counter()
        self.observation = self.backend.reset(self.episode, self.seed)
        self.env_s += time.perf_counter() - t0
        self.steps, self.history = [], []
        self.end_reason, self.error, self._success, self._goal_failures = None, None, None, []
        self.error_kind = None
        return self.observation

    def step(self, action: str | PolicyOutput | None, policy_s: float | None = None) -> SessionStep:
        """Apply one planner output: a skill text, a raw model response, or a PolicyOutput."""
        if self.observation is None:
            raise RuntimeError("EpisodeSession.step() before reset()")
        if self.finished:
            raise RuntimeError(f"episode {self.episode.id} already ended ({self.end_reason})")
        out = self._as_output(action)
        index = self.n_outputs
        prev = self.observation
        prev_feedback = self.history[-1].feedback if self.history else prev.feedback

        # A policy error makes the output unusable whatever text came with it: nothing is executed but
        # the empty step, which fails as the reference's executor does.
        step, parse_error = ("" if out.error else out.step.strip()), out.error
        if not step and out.raw and out.error is None:
            step, parse_error = _parse_raw(out.raw, self.object_words)
        elif looks_like_response(step):
            out.raw = out.raw or step
            step, parse_error = _parse_raw(step, self.object_words)

        kind: StepKind
        raised = False  # the reference's executor would have raised on this output
        info: dict[str, Any] = {}
        if "done" in step:  # the reference's substring rule: "done apple" and "undone" stop too
            kind, success, message, feedback, obs = "done", True, "", "", prev
        else:
            t0 = time.perf_counter()
            result = self.backend.step(step)
            self.env_s += time.perf_counter() - t0
            info = result.info
            invalid = (
                not step
                or parse_error is not None
                or bool(info.get("invalid"))
                or info.get("category") == "invalid"
            )
            kind = "invalid" if invalid else "executed"
            success, obs = result.success, result.observation
            message = result.message or str(info.get("reason") or "")
            feedback = result.feedback
            raised = invalid or bool(info.get("raised") or info.get("exception"))
            if raised and self.rule_set.exception_feedback == "stale":
                feedback = prev_feedback  # the executor raised; the evaluator kept the previous result
                obs = prev
            elif raised:
                feedback = f"failed because {message}"
        obs = dataclasses.replace(obs, feedback=feedback, step_index=index + 1)

        rec = StepRecord(
            index=index,
            step=step,
            raw=out.raw,
            kind=kind,
            success=bool(success) and kind != "invalid",
            message=message,
            feedback=feedback,
            counted=kind != "done",
            category=info.get("category"),
            reason=info.get("reason") or None,
            policy_meta=dict(out.meta),
            policy_error=out.error or parse_error,
            policy_s=policy_s,
        )
        self.steps.append(rec)
        self.history.append(HistoryItem(step=step, feedback=feedback))
        self.observation = obs

        if kind == "done":
            self._end("done")
        elif raised and index == 0:
            self._end("first_step_invalid")
        elif self.n_outputs >= self.max_outputs:
            self._end("step_limit")
        return SessionStep(record=rec, observation=obs, finished=self.finished)

    def fail(self, reason: EndReason, error: str, kind: ErrorKind | None = None) -> None:
        """End the episode as a failure because the policy or the backend broke (or timed out); ``kind``
        says who failed (see :data:`votabench.records.ErrorKind`)."""
        if self.finished:
            return
        self.error = error
        self.error_kind = kind
        self.end_reason = reason
        self._success = False

    def _end(self, reason: EndReason) -> None:
        self.end_reason = reason
        if reason == "first_step_invalid":
            self._success = False
            return
        t0 = time.perf_counter()
        self._success = bool(self.backend.goal_satisfied())
        if not self._success:
            self._goal_failures = _goal_failures(self.backend)
        self.env_s += time.perf_counter() - t0

    @property
    def success(self) -> bool:
        """The final goal check (False until the episode ended)."""
        return bool(self._success)

    # ---------------------------------------------------------------------------------------- record
    def record(self, timings: dict[str, float] | None = None) -> EpisodeRecord:
        e = self.episode
        return EpisodeRecord(
            episode_id=e.id,
            split=e.split,
            task_type=e.task_type,
            type_label=e.type_label,
            scene=e.scene,
            seed=self.seed,
            success=self.success,
            steps=list(self.steps),
            n_outputs=self.n_outputs,
            L=self.L,
            expert_length=e.expert_length,
            n_invalid=self.n_invalid,
            end_reason=self.end_reason or "interrupted",
            first_step_invalid=self.end_reason == "first_step_invalid",
            dropped_by_reference=self.end_reason == "first_step_invalid"
            and self.rule_set.first_step_exception == "drop",
            error=self.error,
            error_kind=self.error_kind,
            goal_failures=list(self._goal_failures),
            timings={"env_s": round(self.env_s, 6), **(timings or {})},
        )

    @staticmethod
    def _as_output(action: str | PolicyOutput | None) -> PolicyOutput:
        if isinstance(action, PolicyOutput):
            step = action.step if isinstance(action.step, str) else ""
            meta = action.meta if isinstance(action.meta, dict) else {}
            return PolicyOutput(step=step, raw=action.raw, meta=meta, error=action.error, infra=action.infra)
        if isinstance(action, str):
            return PolicyOutput(step=action)
        return PolicyOutput(step="", error=f"policy returned {type(action).__name__}, not a step text")


def _goal_failures(backend: Any) -> list[str]:
    """The goal conditions that fail on the final state, from backends that can say (``goal_report()``)."""
    report = getattr(backend, "goal_report", None)
    if report is None:
        return []
    try:
        rep = report()
    except Exception as e:  # a broken report must not lose the episode's record
        return [f"goal report failed: {type(e).__name__}: {e}"]
    if isinstance(rep, dict):
        if rep.get("failed") is not None:
            return [str(x) for x in rep["failed"]]
        rep = rep.get("conditions", [])
    out = []
    for c in rep or ():
        if isinstance(c, dict) and not c.get("ok", True):
            out.append(str(c.get("condition") or c.get("reason") or c))
    return out
