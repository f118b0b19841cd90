"""The collect stage's spec: the tree search's options and what else decides a collection, each declared
once with its default and help (the ``collect`` command's options are generated from these fields, the
collection's manifest records a :class:`CollectConfig`). Validated once, so a bad value fails before any
episode runs."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from votabench.errors import VotabenchError
from votabench.runs.runspec import ExecutorOptions, RunConfig
from votabench.spec import Cli, option, same_as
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

    k: int = option(5, "Candidates sampled per node.")
    temperature: float = option(0.8, "Sampling temperature.")
    alpha: float = option(
        0.5, "Weight of the judge's score in r_total."
    )  # r_total = α·r_proc + (1-α)·5·r_env
    tau: float = option(3.75, "Expand candidates with r_total >= tau.")
    # The final `done` included: the session's limit.
    max_depth: int = option(MAX_OUTPUTS, "Planner outputs per path, done included.")
    max_nodes: int = option(200, "Nodes expanded per episode.")  # sampled at
    max_judge_calls: int = option(2000, "Candidates scored by the judge per episode.")
    max_seconds: float = option(120.0, "Wall time per episode.")
    # None: all, as the paper.
    max_frontier: int | None = option(None, "Keep the best N children per level.")
    judge_batch: int = option(64, "Judge requests per Judge.score call.", cli=None)
    # Candidates with the same step text at one node are one candidate.
    merge_identical: bool = option(
        True, "Merge identical candidates at a node.", cli=Cli(flags=("--merge/--no-merge",))
    )
    # Children that reach a world already in the tree (same level or earlier) are not expanded again: the
    # best-scored one of a level is kept. Needs a backend whose true state has key() (the symbolic one).
    # Off by default, as in the paper: duplicate branches cost nodes but add independent samples.
    merge_states: bool = option(False, "Expand each world state once.")
    rejected_from: RejectedFrom = option("below-tau", "Rejected siblings: below-tau or all.")
    # An episode whose goal already holds at reset teaches only "say done": skip it (status
    # "solved-at-start") rather than write rows from a start state no real task has.
    skip_solved_start: bool = option(True, "Skip episodes whose goal already holds at reset (no rows).")
    # The same world on every machine. On the command line "not given": 0, and no seed for the policy.
    seed: int = option(0, "Layout seed (default 0); also passed to the policy.", cli=Cli(default=None))
    observation: Observation = option(DEFAULT_OBSERVATION, "Backend observation: text, image, both, none.")
    save_images: bool = option(
        True, "Write the node images as files when the backend renders them.", cli=None
    )
    # Which states get an image (with observation image/both): "nodes" renders the expanded nodes only
    # (what the policy sees and the rows show; fast), "all" also every candidate's resulting state, so
    # that a judge can look at it as the paper's GPT-4o judge does.
    render: Render = option("nodes", "Images of: nodes (expanded states) or all (every candidate).")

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


@dataclass(frozen=True)
class CollectConfig(SearchConfig):
    """What decides a collection (recorded in ``collect/manifest.json``, compared on ``--resume`` but for
    the fields marked ``compared=False``): the search's options and the parts it runs with."""

    policy: str = option("noisy-expert", "Sampling policy: a registered name or module:Class.")
    judge: str = option("oracle", "Process-reward judge: a registered name or module:Class.")
    split: str = option("train", "Episodes to search: train (the paper's), seen or unseen.")
    backend: str = option("symbolic", "Simulator backend (needs snapshot/restore).")
    # Constructor options, recorded without secrets (the command builds them from --model, --policy-arg, ...).
    policy_args: dict[str, Any] = option(factory=dict, help="Options of the policy's constructor.", cli=None)
    judge_args: dict[str, Any] = option(factory=dict, help="Options of the judge's constructor.", cli=None)
    backend_args: dict[str, Any] = option(
        factory=dict, help="Options of the backend's constructor.", cli=None
    )
    # As eval's --workers (0: this process; N: N worker processes), in the same words.
    workers: int = same_as(RunConfig, "workers")
    episode_batch: int = option(
        1,
        "Episodes searched at once in one process, their sampling batched (local models).",
        cli=Cli(min=1),
        compared=False,
    )
    executor: str = same_as(ExecutorOptions, "executor")

    @classmethod
    def of(cls, search: SearchConfig, **parts: Any) -> CollectConfig:
        """The collection that runs ``search`` with ``parts`` (policy, judge, split, ...)."""
        return cls(**{f.name: getattr(search, f.name) for f in fields(SearchConfig)}, **parts)

    def search(self) -> SearchConfig:
        """The tree search's own options."""
        return SearchConfig(**{f.name: getattr(self, f.name) for f in fields(SearchConfig)})
