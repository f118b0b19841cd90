"""The reference evaluator's loop rules, in one place: the env and the runner drive episodes with it, and
the tree-search collector applies every candidate through it (``snapshot``/``restore``, ``try_step``),
so training data is collected under exactly the semantics it is evaluated under.

Rules (the reference's ``alfred_evaluator_former.py``; docs/metrics.md), per planner output:

1. Every output counts toward the limit of ``MAX_OUTPUTS`` (25), ``done`` and invalid ones included.
2. An output whose step text contains the substring ``done`` ends the episode and is not executed.
3. Any other output is executed by the backend, its text as it is (not stripped: the reference's
   prefix dispatch sees ``" find apple"`` as no skill). Its feedback is ``"success "`` or
   ``"failed because <message>"``, built by :func:`step_feedback` alone (backends build no feedback).
   An invalid output (empty or unsupported text, an unparsable response, a policy error) or a skill
   that raises (``StepResult.outcome`` ``invalid`` / ``raised``) is one the reference evaluator's
   executor raised on: the prompt then shows the previous step's feedback again
   (``rules.exception_feedback="stale"``), while the observation is the current state (whatever the
   step changed before it raised).
   On the very first output the reference's exception escapes and the episode is dropped from the SR
   denominator. votabench ends the episode there too, but keeps it as a failure
   (``end_reason="first_step_invalid"``); under ``rules.first_step_exception="drop"`` the record also
   says ``dropped_by_reference`` so the reference's denominator can be recomputed
   (``sr_reference_compatible`` in the summary).
4. An answer the reference's parser raises on (``Action: []``, a null answer) drops the episode there
   too: the record says ``dropped_by_reference``; under ``rules.empty_brackets="drop"`` the episode ends
   at once (``end_reason="parser_crash"``), else the value counts as missing and the episode goes on.
5. L is the number of executed or attempted non-``done`` outputs (invalid ones included).
6. Success is the goal check on the final state, once, after ``done`` or the limit.
7. The goal conditions met on the final state are counted for every episode the rules end (GC,
   docs/metrics.md); an episode ended by a crash or a timeout meets none (its state is not checked).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Generic, NamedTuple, TypeVar

from votabench.answer import is_done, parse
from votabench.policies.base import HistoryItem, PolicyOutput, coerce_output
from votabench.runs.records import EndReason, EpisodeRecord, ErrorKind, StepKind, StepRecord
from votabench.runs.redact import scrub
from votabench.vocab import MAX_OUTPUTS
from votabench.world.goals import condition_count
from votabench.world.rules import Rules

if TYPE_CHECKING:
    from votabench.backends.base import Backend, GoalReport, Observation, Snapshot, StepResult
    from votabench.data.models import Episode

T = TypeVar("T")


def step_feedback(result: StepResult, *, raised: bool, previous: str | None, rules: Rules) -> str:
    """The feedback string the next prompt shows for an executed output: the one home of ``"success "``,
    ``"failed because <message>"`` and the stale-feedback rule.

    ``raised``: the reference's executor raised on this output (an invalid text, a raising skill, or an
    output the session found unusable); then the reference keeps its previous result
    (``rules.exception_feedback="stale"``): ``previous``, the feedback of the output before, is shown
    again. ``previous=None`` means there was none to keep, so the error is shown.
    """
    if raised:
        if rules.exception_feedback == "stale" and previous is not None:
            return previous
        return f"failed because {result.message or result.reason}"
    return "success " if result.success else f"failed because {result.message}"


def _parse_raw(text: str, object_words: tuple[str, ...]) -> tuple[str, str | None, bool]:
    """The step text of a raw model response, the parser's error (None when it parsed), and whether the
    reference's parser would have raised on it."""
    parsed = parse(text, object_words)
    return parsed.step, parsed.error, parsed.reference_crash


def looks_like_response(text: str) -> bool:
    """A raw planner response (``Reasoning: … Action: … Object: …``) rather than a bare skill text."""
    return "action:" in text.lower()


@dataclass
class SessionStep:
    """The outcome of one planner output."""

    record: StepRecord
    observation: Observation
    finished: bool


class ResolvedOutput(NamedTuple):
    """A planner output as the session reads it, before anything is executed: the step text it acts on
    (unstripped; ``""`` for an unusable output), the policy's or the parser's error, and whether the
    reference's parser would have raised on it. Two outputs with the same :attr:`key` at the same point
    of an episode have the same outcome."""

    output: PolicyOutput
    step: str
    error: str | None
    crash: bool

    @property
    def key(self) -> tuple[str, bool, bool]:
        return self.step, self.error is not None, self.crash


class SessionSnapshot(NamedTuple):
    """An exact copy of a session's state: the backend's snapshot and the session's own fields (a
    tuple: cheap to make, as the tree search makes one per candidate)."""

    backend: Snapshot
    steps: tuple[StepRecord, ...]
    history: tuple[HistoryItem, ...]
    observation: Observation | None
    end_reason: EndReason | None
    error: str | None
    error_kind: ErrorKind | None
    reference_parser_crash: bool
    success: bool | None
    goal_failures: tuple[str, ...]
    goal_counts: tuple[int, int] | None
    env_s: float

    @property
    def finished(self) -> bool:
        return self.end_reason is not None


@dataclass(slots=True)
class Trial(Generic[T]):
    """What :meth:`EpisodeSession.try_step` found: the step's outcome, the session as it was right after
    it (restore it to go on from there), and what the probe read in that state."""

    outcome: SessionStep
    after: SessionSnapshot
    probed: T | None = None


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
    reference_parser_crash: bool = field(init=False, default=False)
    error_kind: ErrorKind | None = field(init=False, default=None)
    env_s: float = field(init=False, default=0.0)
    _success: bool | None = field(init=False, default=None)
    _goal_failures: list[str] = field(init=False, default_factory=list)
    _goal_counts: tuple[int, int] | None = field(init=False, default=None)  # (met, total) at the end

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
        self._goal_counts = None
        self.reference_parser_crash = False
        self.error_kind = None
        return self.observation

    def resolve(self, action: str | PolicyOutput | None) -> ResolvedOutput:
        """How :meth:`step` reads ``action`` here (nothing is executed; the session is unchanged)."""
        # Coerced before anything is executed: a record that fails to build after the backend stepped
        # would leave the backend one step ahead of the session.
        out = coerce_output(action)
        # A policy error makes the output unusable whatever text came with it: nothing is executed but
        # the empty step, which fails as the reference's executor does. A step text is executed as it is,
        # unstripped, as the reference dispatches it (" find apple" is no skill; "find " finds nothing).
        step, parse_error = ("" if out.error else out.step), out.error
        crash = bool(out.meta.get("reference_parser_crash"))  # flagged by a policy's own parse
        if not step.strip() and out.raw and out.error is None:
            step, parse_error, crashed = _parse_raw(out.raw, self.object_words)
            crash = crash or crashed
        elif looks_like_response(step):
            out.raw = out.raw or step
            step, parse_error, crashed = _parse_raw(step, self.object_words)
            crash = crash or crashed
        return ResolvedOutput(out, step, parse_error, crash)

    def step(
        self, action: str | PolicyOutput | ResolvedOutput | None, policy_s: float | None = None
    ) -> SessionStep:
        """Apply one planner output: a skill text, a raw model response, or a PolicyOutput (or what
        :meth:`resolve` made of one at this same point of the episode)."""
        if self.observation is None:
            raise RuntimeError("EpisodeSession.step() before reset()")
        if self.finished:
            raise RuntimeError(f"episode {self.episode.id} already ended ({self.end_reason})")
        resolved = action if isinstance(action, ResolvedOutput) else self.resolve(action)
        out, step, parse_error, crash = resolved.output, resolved.step, resolved.error, resolved.crash
        index = self.n_outputs
        prev = self.observation
        prev_feedback = self.history[-1].feedback if self.history else prev.feedback
        if crash:
            self.reference_parser_crash = True  # the reference evaluator would drop this episode
        parser_drop = crash and self.rule_set.empty_brackets == "drop"

        kind: StepKind
        raised = False  # the reference's executor would have raised on this output
        result: StepResult | None = None
        if parser_drop:
            # The reference's parser raised before anything was executed: the episode ends here.
            kind, success, feedback, obs = "invalid", False, "", prev
            message = (
                "the reference evaluator's parser raises on this answer (an empty bracketed Action or "
                "Object, or no text) and drops the episode"
            )
            parse_error = parse_error or message
        elif is_done(step):  # the reference's substring rule: "done apple" and "undone" stop too
            kind, success, message, feedback, obs = "done", True, "", "", prev
        else:
            t0 = time.perf_counter()
            result = self.backend.step(step)
            self.env_s += time.perf_counter() - t0
            invalid = not step or parse_error is not None or result.outcome == "invalid"
            kind = "invalid" if invalid else "executed"
            success, obs = result.success, result.observation
            message = result.message or result.reason
            raised = invalid or result.raised
            feedback = step_feedback(result, raised=raised, previous=prev_feedback, rules=self.rule_set)
        obs = dataclasses.replace(obs, feedback=feedback, step_index=index + 1)

        rec = StepRecord(
            index=index,
            step=step,
            raw=out.raw,
            kind=kind,
            success=bool(success) and kind != "invalid",
            message=message,
            feedback=feedback,
            counted=kind != "done" and not parser_drop,  # L: what the backend executed
            category=result.category if result is not None else None,
            reason=(result.reason or None) if result is not None else None,
            policy_meta=dict(out.meta),
            policy_error=out.error or parse_error,
            policy_s=policy_s,
        )
        self.steps.append(rec)
        self.history.append(HistoryItem(step=step, feedback=feedback))
        self.observation = obs

        if kind == "done":
            self._end("done")
        elif parser_drop:
            self._end("parser_crash")
        elif raised and index == 0:
            self._end("first_step_invalid")
        elif self.n_outputs >= self.max_outputs:
            self._end("step_limit")
        return SessionStep(record=rec, observation=obs, finished=self.finished)

    # ------------------------------------------------------------------------------------ branching
    def snapshot(self) -> SessionSnapshot:
        """The session's state, to :meth:`restore` later (the tree search branches from it)."""
        return SessionSnapshot(
            self.backend.snapshot(),
            tuple(self.steps),
            tuple(self.history),
            self.observation,
            self.end_reason,
            self.error,
            self.error_kind,
            self.reference_parser_crash,
            self._success,
            tuple(self._goal_failures),
            self._goal_counts,
            self.env_s,
        )

    def restore(self, snap: SessionSnapshot) -> None:
        """Return to a snapshot of this session (of this episode, on this backend); it stays valid."""
        self.backend.restore(snap.backend)
        self.steps, self.history = list(snap.steps), list(snap.history)
        self.observation, self.end_reason = snap.observation, snap.end_reason
        self.error, self.error_kind = snap.error, snap.error_kind
        self.reference_parser_crash, self._success = snap.reference_parser_crash, snap.success
        self._goal_failures, self.env_s = list(snap.goal_failures), snap.env_s
        self._goal_counts = snap.goal_counts

    def try_step(
        self,
        action: str | PolicyOutput | ResolvedOutput | None,
        policy_s: float | None = None,
        probe: Callable[[SessionStep], T] | None = None,
    ) -> Trial[T]:
        """What :meth:`step` would do with ``action``, without committing it: the session (and its
        backend) is left as it was. ``probe(outcome)`` is called in the state right after the step (to
        read the backend there, e.g. ``backend.describe()``); its result is :attr:`Trial.probed`."""
        before = self.snapshot()
        try:
            outcome = self.step(action, policy_s)
            probed = probe(outcome) if probe is not None else None
            after = self.snapshot()
        finally:
            self.restore(before)
        return Trial(outcome, after, probed)

    def fail(self, reason: EndReason, error: str, kind: ErrorKind | None = None) -> None:
        """End the episode as a failure because the policy or the backend broke (or timed out); ``kind``
        says who failed (see :data:`votabench.runs.records.ErrorKind`)."""
        if self.finished:
            return
        self.error = error
        self.error_kind = kind
        self.end_reason = reason
        self._success = False
        self._goal_counts = _no_progress(self.episode)

    def _end(self, reason: EndReason) -> None:
        self.end_reason = reason
        t0 = time.perf_counter()
        report = _goal_report(self.backend)
        # Counted on the final state however the rules ended the episode, as ALFRED counts them.
        self._goal_counts = None if isinstance(report, str) else (report.n_met, len(report.conditions))
        if reason in ("first_step_invalid", "parser_crash"):
            self._success = False  # the rules end these as failures, without a goal check
        else:
            self._success = bool(self.backend.goal_satisfied())
            if not self._success:
                self._goal_failures = [report] if isinstance(report, str) else list(report.failures)
        self.env_s += time.perf_counter() - t0

    @property
    def dropped_by_reference(self) -> bool:
        """The reference evaluator would leave this episode out of its results (and its SR denominator):
        its first step raised (under ``first_step_exception="drop"``), or its parser raised on an answer."""
        first = self.end_reason == "first_step_invalid" and self.rule_set.first_step_exception == "drop"
        return first or self.reference_parser_crash

    @property
    def success(self) -> bool:
        """The final goal check (False until the episode ended)."""
        return bool(self._success)

    # ---------------------------------------------------------------------------------------- record
    def record(self, timings: dict[str, float] | None = None) -> EpisodeRecord:
        """The episode's record, with secrets masked (a server may echo an API key in an answer or an
        error; a URL may carry one): records are written as they are (:mod:`votabench.runs.redact`)."""
        e = self.episode
        # An episode that never ended (a replay cut short) met none of its conditions, as a crash.
        counts = self._goal_counts if self.finished else _no_progress(e)
        rec = EpisodeRecord(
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
            dropped_by_reference=self.dropped_by_reference,
            error=self.error,
            error_kind=self.error_kind,
            goal_failures=list(self._goal_failures),
            goal_conditions_met=counts[0] if counts else None,
            goal_conditions_total=counts[1] if counts else None,
            timings={"env_s": round(self.env_s, 6), **(timings or {})},
        )
        data = rec.model_dump()
        clean = scrub(data)
        return rec if clean is data else EpisodeRecord.model_validate(clean)


def _goal_report(backend: Backend) -> GoalReport | str:
    """Which goal conditions hold on the final state, or why the backend could not say."""
    try:
        return backend.goal_report()
    except Exception as e:  # a broken report must not lose the episode's record
        return f"goal report failed: {type(e).__name__}: {e}"


def _no_progress(episode: Episode) -> tuple[int, int] | None:
    """(0, the episode's condition count): a crashed episode meets none; None for an unknown task type."""
    try:
        return 0, condition_count(episode)
    except ValueError:
        return None
