"""The step-wise tree search over one episode (paper §3.2): sample, execute, score, expand, backtrack.

Breadth-first: every node of a level is expanded before the next level, so the first path found is
one of the shortest the policy and judge allow; within a level the nodes go best path score first.
A path ends with a ``done`` output at a node whose state satisfies the goal.

Every candidate is applied through the evaluator's own :class:`~votabench.loop.session.EpisodeSession`
(``try_step`` from the node's session snapshot), so collection runs under exactly the rules an episode
is evaluated under: the unstripped dispatch, the ``done`` rule, the feedback rule, the first-step-invalid
and parser-crash ends, the policy-error rule and the output limit, all under one :class:`Rules` given by
the caller. A candidate the session ended (other than by ``done``) is never expanded.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from typing import Any

from votabench.backends.base import Backend, Observation, Snapshot
from votabench.data.models import Episode
from votabench.loop.session import EpisodeSession, ResolvedOutput, SessionSnapshot, SessionStep
from votabench.policies.base import (
    AgentInput,
    EpisodeView,
    HistoryItem,
    Judge,
    JudgePrivileged,
    JudgeRequest,
    PolicyOutput,
    Privileged,
    SamplingPolicy,
    is_privileged,
)
from votabench.runs.records import EndReason, StepKind, StepRecord
from votabench.world.rules import Rules
from votabench_treesearch.config import SearchConfig


def normalize_step(step: str) -> str:
    """Case and spacing folded: two steps that differ only so are one step for the rows' pairs."""
    return " ".join(step.lower().split())


@dataclass
class Candidate:
    """One distinct step proposed at a node, with its execution outcome and scores."""

    index: int  # position among the node's candidates
    step: str  # the step text the session acted on, unstripped ("" for an unusable output)
    raw: str | None  # the policy's response text (reasoning included) of the first sample
    n_samples: int = 1  # how many of the K samples proposed this step (same step, same verdict)
    # The session's verdict: the output's kind (None for an infrastructure failure, which is not applied)
    # and the episode's end right after it (None while the episode goes on).
    kind: StepKind | None = None
    end_reason: EndReason | None = None
    success: bool | None = None  # the episode's success where this output ended it (the session's)
    done: bool = False
    executed: bool = False  # r_env: executed successfully (for done: the goal holds)
    feedback: str = ""  # the session's feedback string ("" for done)
    state_text: str | None = None  # describe() of the state the step leads to; None for done
    r_proc: float | None = None  # the judge's score; None when unscored (budget) or unparsable
    # "judge"; "goal" for done (decided by the goal check, not the judge); "unjudged" when no judge score
    # could reach tau (a failed step with alpha = 0.5), so the judge was not asked
    scored_by: str = "judge"
    r_total: float | None = None
    expanded: bool = False
    error: str | None = None  # the policy's or the parser's error for this sample
    world_key: Any = field(default=None, repr=False)  # hashable key of the world it leads to, if known
    observation: Observation | None = field(default=None, repr=False)
    after: SessionSnapshot | None = field(default=None, repr=False)  # the session right after the step
    record: StepRecord | None = field(default=None, repr=False)  # the session's record of the output

    @property
    def ended(self) -> bool:
        """The session ended the episode at this output (``done``, a first-step invalid, ...)."""
        return self.end_reason is not None

    def r_total_bounds(self, cfg: SearchConfig) -> tuple[float, float]:
        """Known score, or its range when the judge never scored it (budget ran out)."""
        if self.r_total is not None:
            return self.r_total, self.r_total
        return cfg.r_total(0.0, self.executed), cfg.r_total(5.0, self.executed)


@dataclass
class Node:
    """A state reached by a path of executed candidates; ``depth`` planner outputs precede it."""

    id: int
    depth: int
    parent: Node | None
    via: Candidate | None  # the parent's candidate that led here
    saved: SessionSnapshot = field(repr=False)  # the episode's session at this node
    observation: Observation = field(repr=False)  # the session's, with the node's image where rendered
    state_text: str = ""
    candidates: list[Candidate] = field(default_factory=list)
    path_score: float = 0.0  # sum of r_total along the path from the root: orders a level's nodes

    @property
    def snapshot(self) -> Snapshot:
        """The backend's snapshot of this node's state."""
        return self.saved.backend

    @property
    def history(self) -> list[HistoryItem]:
        return list(self.saved.history)


@dataclass
class PathStep:
    """One step of a successful path: the node, the chosen candidate and its siblings."""

    node: Node
    chosen: Candidate

    @property
    def siblings(self) -> list[Candidate]:
        return [c for c in self.node.candidates if c is not self.chosen]


@dataclass
class SearchStats:
    nodes: int = 0  # nodes expanded (sampled at)
    candidates: int = 0  # distinct candidates after merging
    samples: int = 0  # policy samples before merging
    judge_calls: int = 0  # candidates scored by the judge
    judge_batches: int = 0
    max_depth: int = 0
    env_s: float = 0.0
    policy_s: float = 0.0
    judge_s: float = 0.0
    total_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class SearchResult:
    episode: Episode
    # "success", "exhausted", "max-depth", "budget-nodes", "budget-judge", "budget-time", "solved-at-start"
    status: str
    path: list[PathStep]
    stats: SearchStats
    root: Node
    nodes: list[Node] = field(default_factory=list)  # every expanded node, in expansion order

    @property
    def success(self) -> bool:
        return self.status == "success"


class _Clock:
    """Adds the wall time of a block to one of the stats' buckets."""

    def __init__(self, stats: SearchStats) -> None:
        self.stats = stats

    def timed(self, bucket: str, fn: Callable[..., Any], *args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            setattr(self.stats, bucket, getattr(self.stats, bucket) + time.perf_counter() - t0)


Renderer = Callable[[Episode, Any], Any]  # (episode, snapshot) -> image of that state


@dataclass
class SampleRequest:
    """What a search asks its driver for: ``k`` samples at ``temperature`` for each input (one per node).

    The driver answers with one list of outputs per input, and adds the time it took to
    ``stats.policy_s`` (its share of a batch shared with other episodes' requests).
    """

    inputs: list[AgentInput]
    k: int
    temperature: float
    stats: SearchStats


SearchSteps = Generator[SampleRequest, "Sequence[Sequence[PolicyOutput]]", SearchResult]


def search_episode(
    backend: Backend,
    episode: Episode,
    policy: SamplingPolicy,
    judge: Judge,
    cfg: SearchConfig,
    renderer: Renderer | None = None,
    *,
    rules: Rules,
) -> SearchResult:
    """Search one episode under ``rules`` (the backend's own); the backend is left in an arbitrary state.

    With ``renderer``, each expanded node's observation gets the image of its state just before the
    policy sees it (the backend itself then renders nothing: candidates need no images).
    """
    steps = search_steps(
        backend,
        episode,
        judge,
        cfg,
        renderer,
        rules=rules,
        level_batch=False,
        privileged=is_privileged(policy),
    )
    try:
        req = next(steps)
        while True:
            t0 = time.perf_counter()
            outs: list[Sequence[PolicyOutput]] = [
                policy.sample(inp, req.k, req.temperature) for inp in req.inputs
            ]
            req.stats.policy_s += time.perf_counter() - t0
            req = steps.send(outs)
    except StopIteration as stop:
        return stop.value  # type: ignore[no-any-return]


def search_steps(
    backend: Backend,
    episode: Episode,
    judge: Judge,
    cfg: SearchConfig,
    renderer: Renderer | None = None,
    *,
    rules: Rules,
    level_batch: bool = True,
    privileged: bool = False,
) -> SearchSteps:
    """The search of one episode as a generator: it yields a :class:`SampleRequest` whenever it needs
    the policy, and returns the :class:`SearchResult`. A driver can so batch many episodes' requests.

    ``rules``: the episode's loop rules, the ones the backend was built with (one object for both).
    ``level_batch``: ask for every node of a level in one request (the nodes after a goal node of the
    level are then sampled for nothing); otherwise one request per node, as a one-episode search does.
    The search itself (order, budgets, scores, rows) is the same either way for the same samples.
    The backend is used only between requests, so one backend must serve one search at a time.
    ``privileged``: the policy is a privileged one (``is_privileged``), so its inputs carry the episode
    and the true state; others see the episode view and the observation only. The judge gets the
    episode and the true states around each step only if it is privileged itself.
    """
    t_start = time.perf_counter()
    stats = SearchStats()
    clock = _Clock(stats)
    deadline = t_start + cfg.max_seconds

    session = EpisodeSession(backend, episode, seed=cfg.seed, rules=rules)
    obs = clock.timed("env_s", session.reset)
    root = Node(
        id=0,
        depth=0,
        parent=None,
        via=None,
        saved=clock.timed("env_s", session.snapshot),
        observation=obs,
        state_text=clock.timed("env_s", backend.describe),
    )
    if cfg.skip_solved_start and clock.timed("env_s", backend.goal_satisfied):
        stats.total_s = time.perf_counter() - t_start
        return SearchResult(episode=episode, status="solved-at-start", path=[], stats=stats, root=root)
    expander = _Expander(session, episode, cfg, clock, privileged_judge=is_privileged(judge))
    next_id = 1
    frontier = [root]
    expanded: list[Node] = []
    seen: set[Any] = set()  # world keys of the nodes created so far
    root_key = _world_key(backend)
    if root_key is not None:
        seen.add(root_key)
    status = "exhausted"
    path: list[PathStep] = []

    for depth in range(cfg.max_depth):
        stats.max_depth = depth
        level: list[Node] = []  # nodes expanded at this level, in order
        pending: list[tuple[Candidate, JudgeRequest]] = []
        stop: str | None = None
        queue: list[tuple[Node, Sequence[PolicyOutput]]] = []
        todo = frontier[: max(0, cfg.max_nodes - stats.nodes)] if level_batch else []
        if todo and time.perf_counter() <= deadline:
            inputs = [
                _node_input(session, episode, node, renderer, clock, privileged=privileged) for node in todo
            ]
            outs = yield SampleRequest(inputs, cfg.k, cfg.temperature, stats)
            queue = list(zip(todo, outs, strict=True))
        for i, node in enumerate(frontier):
            if stats.nodes >= cfg.max_nodes:
                stop = "budget-nodes"
                break
            if time.perf_counter() > deadline:
                stop = "budget-time"
                break
            if level_batch and i >= len(queue):
                stop = "budget-time"  # the deadline passed before the level was sampled
                break
            stats.nodes += 1
            level.append(node)
            expanded.append(node)
            if level_batch:
                outputs = queue[i][1]
            else:
                inp = _node_input(session, episode, node, renderer, clock, live=True, privileged=privileged)
                (outputs,) = yield SampleRequest([inp], cfg.k, cfg.temperature, stats)
            goal_node = expander.expand(node, outputs, pending)
            if goal_node is not None:
                _score(judge, pending, cfg, stats, clock)
                path = _backtrack(node, goal_node)
                status = "success"
                break
            if len(pending) >= cfg.judge_batch and not _score(judge, pending, cfg, stats, clock):
                stop = "budget-judge"
                break
        if status == "success":
            break
        if stop is None and pending and not _score(judge, pending, cfg, stats, clock):
            stop = "budget-judge"
        if stop is not None:
            status = stop
            break
        if depth + 1 >= cfg.max_depth:
            status = "max-depth"  # a child here could only say `done` after the limit
            break
        frontier = []
        children = [c for n in level for c in n.candidates if _selectable(c, cfg)]
        if cfg.merge_states:
            children = _merge_worlds(children, seen)
        if cfg.max_frontier is not None and len(children) > cfg.max_frontier:
            keep = sorted(children, key=lambda c: -(c.r_total or 0.0))[: cfg.max_frontier]
            keep_ids = {id(c) for c in keep}
            children = [c for c in children if id(c) in keep_ids]  # back in BFS order
        seen.update(c.world_key for c in children if c.world_key is not None)
        owner = {id(c): n for n in level for c in n.candidates}
        # Best paths first within the level (stable): where several paths reach the goal at the same
        # depth, the first found is the one with the best scores, e.g. the expert's wording of a step.
        children.sort(key=lambda c: -(owner[id(c)].path_score + (c.r_total or 0.0)))
        for cand in children:
            parent = owner[id(cand)]
            cand.expanded = True
            assert cand.after is not None and cand.observation is not None  # an applied, unended step
            frontier.append(
                Node(
                    id=next_id,
                    depth=depth + 1,
                    parent=parent,
                    via=cand,
                    saved=cand.after,
                    observation=cand.observation,
                    state_text=cand.state_text or "",
                    path_score=parent.path_score + (cand.r_total or 0.0),
                )
            )
            next_id += 1
        for n in level:  # only expanded children keep their sessions and (possibly image) observations
            for c in n.candidates:
                if not c.expanded:
                    c.after = c.observation = None
        if not frontier:
            status = "exhausted"
            break

    stats.total_s = time.perf_counter() - t_start
    return SearchResult(episode=episode, status=status, path=path, stats=stats, root=root, nodes=expanded)


def _node_input(
    session: EpisodeSession,
    episode: Episode,
    node: Node,
    renderer: Renderer | None,
    clock: _Clock,
    live: bool = False,
    privileged: bool = False,
) -> AgentInput:
    """What the policy sees at ``node`` (its image rendered first, where asked).

    ``live``: the privileged state is the backend's own object, valid until the next restore (the
    one-node-at-a-time search); otherwise a copy, since a level's inputs are all built before sampling.
    """
    if renderer is not None and node.observation.image is None:
        image = clock.timed("env_s", renderer, episode, node.snapshot)
        node.observation = dataclasses.replace(node.observation, image=image)
    clock.timed("env_s", session.restore, node.saved)
    secret = None
    if privileged:  # only a privileged policy (expert-like) gets the episode's plan and the true state
        backend = session.backend
        state = getattr(backend, "state", None) if live else clock.timed("env_s", _true_state_copy, backend)
        secret = Privileged(episode, state)
    return AgentInput(
        lane=0,
        episode=EpisodeView.of(episode),
        observation=node.observation,
        history=node.history,
        privileged=secret,
    )


def _merge_worlds(children: list[Candidate], seen: set[Any]) -> list[Candidate]:
    """Keep one child per new world: the best-scored (the first among equals); drop known worlds."""
    best: dict[Any, Candidate] = {}
    for c in children:
        k = c.world_key
        if k is None or k in seen:
            continue
        if k not in best or (c.r_total or 0.0) > (best[k].r_total or 0.0):
            best[k] = c
    keep = {id(c) for c in best.values()}
    return [c for c in children if c.world_key is None or id(c) in keep]


def _selectable(c: Candidate, cfg: SearchConfig) -> bool:
    """A child to expand: an output after which the session goes on, scored at least tau."""
    return not c.ended and c.r_total is not None and c.r_total >= cfg.tau


@dataclass(frozen=True, slots=True)
class _After:
    """What the search reads in the state right after a step (see ``EpisodeSession.try_step``)."""

    state_text: str
    world_key: Any  # with merge_states only
    state: Any  # a copy of the true state, for a privileged judge; else None


class _Expander:
    """Applies a node's sampled candidates through the episode's session and queues judge requests."""

    def __init__(
        self,
        session: EpisodeSession,
        episode: Episode,
        cfg: SearchConfig,
        clock: _Clock,
        *,
        privileged_judge: bool,
    ) -> None:
        self.session, self.backend, self.episode = session, session.backend, episode
        self.view = EpisodeView.of(episode)
        self.cfg, self.clock, self.stats = cfg, clock, clock.stats
        self.privileged_judge = privileged_judge

    def expand(
        self, node: Node, outputs: Sequence[PolicyOutput], pending: list[tuple[Candidate, JudgeRequest]]
    ) -> Candidate | None:
        """Apply the node's candidates; queue their judge requests; return a successful ``done``."""
        session, clock, cfg = self.session, self.clock, self.cfg
        clock.timed("env_s", session.restore, node.saved)
        # The true state before the step, for a privileged judge only.
        before = clock.timed("env_s", _true_state_copy, self.backend) if self.privileged_judge else None
        self.stats.samples += len(outputs)
        by_key: dict[Any, Candidate] = {}
        todo: list[tuple[Candidate, ResolvedOutput]] = []
        for sample in outputs:
            r = session.resolve(sample)
            out, index = r.output, len(node.candidates)
            if out.error and out.infra:
                # The server or the network failed, not the model: the evaluator ends such an episode
                # as an infrastructure error (the runner's rule), so this branch ends unapplied.
                key: Any = ("infra",)
                cand = Candidate(index, "", None, end_reason="error", success=False, error=out.error)
                cand.scored_by = "unjudged"
            else:
                # Outputs the session reads alike (the same step text, unstripped, and the same error
                # and parser-crash flags) have the same outcome here: they are one candidate.
                key, cand = r.key, Candidate(index, r.step, out.raw or out.step)
            if not cfg.merge_identical:
                key = (index,)
            if key in by_key:
                by_key[key].n_samples += 1
                continue
            by_key[key] = cand
            node.candidates.append(cand)
            if cand.end_reason is None:
                todo.append((cand, r))
        self.stats.candidates += len(node.candidates)

        goal: Candidate | None = None
        for cand, resolved in todo:
            trial = clock.timed("env_s", session.try_step, resolved, None, self._probe)
            self._take(cand, trial.outcome, trial.after, trial.probed)
            if cand.done:
                cand.scored_by = "goal"
                cand.r_proc = 5.0 if cand.executed else 0.0
                cand.r_total = cfg.r_total(cand.r_proc, cand.executed)
                if cand.executed and goal is None:
                    goal = cand
                continue
            if cfg.r_total(5.0, cand.executed) < cfg.tau:
                cand.scored_by = "unjudged"  # no judge score could lift it to tau (a failed step): no call
                continue
            after = trial.probed
            assert after is not None  # probed for every output but done
            secret = JudgePrivileged(self.episode, before, after.state) if self.privileged_judge else None
            req = JudgeRequest(
                episode=self.view,
                history=node.history,
                step=cand.step,
                executed=cand.executed,
                feedback=cand.feedback,
                state_text=after.state_text,
                image=trial.outcome.observation.image,
                privileged=secret,
            )
            pending.append((cand, req))
        return goal

    def _probe(self, outcome: SessionStep) -> _After | None:
        """The state after a step: its text, its world key, and the true state for a privileged judge."""
        if outcome.record.kind == "done":
            return None  # `done` is not executed: it leads to no new state
        b = self.backend
        state = _true_state_copy(b) if self.privileged_judge else None
        key = _world_key(b) if self.cfg.merge_states else None
        return _After(b.describe(), key, state)

    @staticmethod
    def _take(cand: Candidate, outcome: SessionStep, after: SessionSnapshot, probed: _After | None) -> None:
        """The session's verdict on the candidate."""
        rec = outcome.record
        cand.record, cand.kind, cand.end_reason = rec, rec.kind, after.end_reason
        cand.success = after.success if after.finished else None
        cand.done = rec.kind == "done"
        cand.executed = bool(after.success) if cand.done else rec.success
        cand.feedback = rec.feedback
        cand.error = rec.policy_error
        cand.observation, cand.after = outcome.observation, after
        if probed is not None:
            cand.state_text, cand.world_key = probed.state_text, probed.world_key


def _world_key(backend: Backend) -> Any:
    """A hashable key of the backend's true world (``WorldState.key()``), or None where it has none."""
    key = getattr(getattr(backend, "state", None), "key", None)
    return key() if callable(key) else None


def _true_state_copy(backend: Backend) -> Any:
    """An independent copy of the backend's true state (None where it has none, e.g. AI2-THOR)."""
    state = getattr(backend, "state", None)
    copy = getattr(state, "copy", None)
    return copy() if callable(copy) else None


def _score(
    judge: Judge,
    pending: list[tuple[Candidate, JudgeRequest]],
    cfg: SearchConfig,
    stats: SearchStats,
    clock: _Clock,
) -> bool:
    """Score the queued candidates in batches; False when the judge budget stopped it (queue kept)."""
    while pending:
        room = cfg.max_judge_calls - stats.judge_calls
        if room <= 0:
            return False
        batch = pending[: min(cfg.judge_batch, room)]
        scores = clock.timed("judge_s", judge.score, [r for _, r in batch])
        if len(scores) != len(batch):
            raise RuntimeError(
                f"judge {getattr(judge, 'name', judge)!r} gave {len(scores)} scores for {len(batch)} requests"
            )
        stats.judge_calls += len(batch)
        stats.judge_batches += 1
        for (cand, _), s in zip(batch, scores, strict=True):
            cand.r_proc = None if s is None else max(0.0, min(5.0, float(s)))
            # An unparsable judge answer counts as 0 for the search but stays None in the data.
            cand.r_total = cfg.r_total(cand.r_proc or 0.0, cand.executed)
        del pending[: len(batch)]
    return True


def _backtrack(node: Node, done: Candidate) -> list[PathStep]:
    steps = [PathStep(node=node, chosen=done)]
    while node.parent is not None:
        assert node.via is not None
        steps.append(PathStep(node=node.parent, chosen=node.via))
        node = node.parent
    steps.reverse()
    return steps
