"""Options of the tree search, validated once so a bad value fails before any episode runs."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from votabench.errors import VotabenchError
from votabench.vocab import DEFAULT_OBSERVATION, MAX_OUTPUTS, OBSERVATION_MODES, ObservationMode

RejectedFrom = Literal["below-tau", "all"]
Observation = ObservationMode
Render = Literal["nodes", "all"]


class SearchConfigError(VotabenchError, ValueError):
    """A tree-search option is out of range; the message names it."""


@dataclass(frozen=True)
class SearchConfig:
    """Parameters of the step-wise tree search (paper §3.2 and appendix "Data Construction Details").

    Defaults are the paper's: K = 5 samples at temperature 0.8, alpha = 0.5, tau = 3.75, depth <= 25.
    The budgets are ours: the paper states none, but a search over a weak policy must stop somewhere.
    """

    k: int = 5  # candidates sampled per expanded node
    temperature: float = 0.8
    alpha: float = 0.5  # r_total = alpha * r_proc + (1 - alpha) * 5 * r_env
    tau: float = 3.75  # candidates with r_total >= tau are expanded
    max_depth: int = MAX_OUTPUTS  # planner outputs on a path, the final `done` included (the session's limit)
    max_nodes: int = 200  # nodes expanded (sampled at) per episode
    max_judge_calls: int = 2000  # candidates scored by the judge per episode
    max_seconds: float = 120.0  # wall time per episode
    max_frontier: int | None = (
        None  # keep at most this many best children per level (None: all, as the paper)
    )
    judge_batch: int = 64  # judge requests per Judge.score call
    merge_identical: bool = True  # candidates with the same step text at one node are one candidate
    # Children that reach a world already in the tree (same level or earlier) are not expanded again: the
    # best-scored one of a level is kept. Needs a backend whose true state has key() (the symbolic one).
    # Off by default, as in the paper: duplicate branches cost nodes but add independent samples.
    merge_states: bool = False
    rejected_from: RejectedFrom = "below-tau"  # which siblings become rejected actions/states
    # An episode whose goal already holds at reset teaches only "say done": skip it (status
    # "solved-at-start") rather than write rows from a start state no real task has.
    skip_solved_start: bool = True
    seed: int = 0  # layout seed of the backend (the same world on every machine)
    observation: Observation = DEFAULT_OBSERVATION  # what the backend renders into observations
    save_images: bool = True  # write the node images as files when the backend renders them
    # Which states get an image (with observation image/both): "nodes" renders the expanded nodes only
    # (what the policy sees and the rows show; fast), "all" also every candidate's resulting state, so
    # that a judge can look at it as the paper's GPT-4o judge does.
    render: Render = "nodes"

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise SearchConfigError(f"tree-search option {name}={getattr(self, name)!r}: {why}")

        if self.k < 1:
            bad("k", "must be >= 1")
        if not (self.temperature >= 0 and math.isfinite(self.temperature)):
            bad("temperature", "must be a finite number >= 0")
        if not 0.0 <= self.alpha <= 1.0:
            bad("alpha", "must be in [0, 1]")
        if not 0.0 <= self.tau <= 5.0:
            bad("tau", "must be in [0, 5] (r_total is on the 0-5 scale)")
        if not 1 <= self.max_depth <= MAX_OUTPUTS:
            n = MAX_OUTPUTS
            bad("max_depth", f"must be in [1, {n}] (the benchmark stops after {n} planner outputs)")
        if self.max_nodes < 1:
            bad("max_nodes", "must be >= 1")
        if self.max_judge_calls < 0:
            bad("max_judge_calls", "must be >= 0")
        if not self.max_seconds > 0:
            bad("max_seconds", "must be > 0")
        if self.max_frontier is not None and self.max_frontier < 1:
            bad("max_frontier", "must be >= 1 or None")
        if self.judge_batch < 1:
            bad("judge_batch", "must be >= 1")
        if self.rejected_from not in ("below-tau", "all"):
            bad("rejected_from", "must be 'below-tau' or 'all'")
        if self.observation not in OBSERVATION_MODES:
            bad("observation", f"must be one of {', '.join(OBSERVATION_MODES)}")
        if self.render not in ("nodes", "all"):
            bad("render", "must be 'nodes' or 'all'")

    def r_total(self, r_proc: float, executed: bool) -> float:
        """The hybrid score: the binary feasibility is scaled to 0-5 before weighting (paper appendix)."""
        return self.alpha * r_proc + (1.0 - self.alpha) * (5.0 if executed else 0.0)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SearchConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise SearchConfigError(f"unknown tree-search option(s): {', '.join(unknown)}")
        return cls(**d)
