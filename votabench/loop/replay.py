"""Replaying a recorded sequence of planner outputs: one implementation, through :class:`EpisodeSession`.

``votabench leaderboard verify`` (a submission's outputs), ``votabench fidelity`` (the upstream plans and
the project's expert plans) and ``votabench report`` (a run's trajectory strips) all re-execute steps
with :func:`replay`, so the loop rules they apply (the ``done`` substring rule, invalid outputs, stale
feedback, the output limit, the final goal check) are the session's, never a second copy.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from votabench.loop.session import EpisodeSession, SessionStep
from votabench.policies.base import PolicyOutput
from votabench.vocab import MAX_OUTPUTS

if TYPE_CHECKING:
    from votabench.backends.base import Backend
    from votabench.data.models import Episode
    from votabench.runs.records import EndReason, EpisodeRecord, StepRecord
    from votabench.world.rules import Rules


class ReplayError(Exception):
    """The sequence does not fit the episode as replayed (it ends early, or runs on past the end)."""


def output_of(step: StepRecord) -> PolicyOutput:
    """The planner output that reproduces a recorded step: its step text, raw response and policy meta
    as recorded, and its policy error (an output with an error executes nothing but the empty step, as
    when it was recorded)."""
    meta = dict(step.policy_meta)
    if step.policy_error is None:
        return PolicyOutput(step=step.step, raw=step.raw, meta=meta)
    return PolicyOutput(step="", raw=step.raw, meta=meta, error=step.policy_error)


def replay(
    backend: Backend,
    episode: Episode,
    outputs: Iterable[str | PolicyOutput],
    *,
    rules: str | Rules | None = "reference",
    seed: int = 0,
    max_outputs: int = MAX_OUTPUTS,
    end: EndReason | None = None,
    on_reset: Callable[[EpisodeSession], Any] | None = None,
    on_step: Callable[[EpisodeSession, SessionStep], Any] | None = None,
    strict: bool = True,
) -> EpisodeRecord:
    """Feed ``outputs`` in order to a fresh session on ``backend`` (layout ``seed``, ``rules``) and return
    the episode's record.

    The outputs must end the episode (``done``, the ``max_outputs`` limit, an invalid first output), or
    ``end`` names how the recorded episode ended instead (``"error"``, ``"timeout"``): the session is
    then failed that way. ``on_reset`` sees the session after the reset, ``on_step`` after every output
    (the backend's state is then the state after that output). Raises :class:`ReplayError` when the
    outputs run past the episode's end, or stop before it without ``end``; with ``strict=False`` the
    outputs past the end are left unexecuted instead (the record says where and why the episode ended).
    """
    session = EpisodeSession(backend, episode, seed=seed, rules=rules, max_outputs=max_outputs)
    session.reset()
    if on_reset is not None:
        on_reset(session)
    outputs = list(outputs)
    for i, out in enumerate(outputs):
        if session.finished:
            if not strict:
                break
            raise ReplayError(
                f"the sequence has {len(outputs)} outputs, but the episode ended after {i} "
                f"({session.end_reason})"
            )
        stepped = session.step(out)
        if on_step is not None:
            on_step(session, stepped)
    if not session.finished:
        if end is None and not strict:
            return session.record()  # the record says "interrupted"
        if end is None:
            raise ReplayError(
                f"the sequence's {len(outputs)} outputs end without 'done' or the "
                f"{session.max_outputs}-output limit"
            )
        session.fail(end, f"recorded {end}")
    elif end is not None and strict:
        raise ReplayError(
            f"the sequence is marked as ended by {end}, but its outputs end it ({session.end_reason})"
        )
    return session.record()
