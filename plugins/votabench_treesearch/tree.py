"""The step-wise tree search over one episode (paper §3.2): sample, execute, score, expand, backtrack.

Breadth-first: every node of a level is expanded before the next level, so the first path found is
one of the shortest the policy and judge allow; within a level the nodes go best path score first.
A path ends with a ``done`` output at a node whose state satisfies the goal: the session's semantics
(the goal is checked when the planner says done).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from typing import Any

from votabench.backends.base import Backend, Observation
from votabench.data.models import Episode
from votabench.policies.base import (
    AgentInput,
    EpisodeView,
    HistoryItem,
    Judge,
    JudgeRequest,
    PolicyOutput,
    Privileged,
    SamplingPolicy,
    is_privileged,
)
from votabench.session import looks_like_response, step_feedback
from votabench.world.rules import Rules
from votabench_treesearch.builtin import Transition
from votabench_treesearch.config import SearchConfig


def is_done(step: str) -> bool:
    """The evaluator stops on the substring ``done`` anywhere in the step (``alfred_evaluator_former.py``)."""
    return "done" in step


def normalize_step(step: str) -> str:
    """The key under which identical candidates merge: case and spacing do not make a new step."""
    return " ".join(step.lower().split())


def resolve_step(out: PolicyOutput, object_words: Sequence[str]) -> tuple[str, str | None]:
    """The skill text of a policy output, parsing a raw Reasoning/Action/Object answer as the session does."""
    step = out.step.strip() if isinstance(out.step, str) else ""
    text = step if looks_like_response(step) else (out.raw if not step and out.error is None else None)
    if text:
        from votabench.policies.parsing import parse_response

        parsed = parse_response(text, list(object_words))
        return parsed.step, parsed.error
    return step, out.error


@dataclass
class Candidate:
    """One distinct step proposed at a node, with its execution outcome and scores."""

    index: int  # position among the node's candidates
    step: str
    raw: str | None  # the policy's response text (reasoning included) of the first sample
    n_samples: int = 1  # how many of the K samples proposed this step
    done: bool = False
    executed: bool = False  # r_env: executed successfully (for done: the goal holds)
    feedback: str = ""
    state_text: str | None = None  # describe() of the state the step leads to; None for done
    r_proc: float | None = None  # the judge's score; None when unscored (budget) or unparsable
    # "judge"; "goal" for done (decided by the goal check, not the judge); "unjudged" when no judge score
    # could reach tau (a failed step with alpha = 0.5), so the judge was not asked
    scored_by: str = "judge"
    r_total: float | None = None
    expanded: bool = False
    error: str | None = None  # a policy error recorded for this sample
    world_key: Any = field(default=None, repr=False)  # hashable key of the world it leads to, if known
    observation: Observation | None = field(default=None, repr=False)
    snapshot: Any = field(default=None, repr=False)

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
    snapshot: Any = field(repr=False)
    observation: Observation = field(repr=False)
    state_text: str = ""
    history: list[HistoryItem] = field(default_factory=list)
    candidates: list[Candidate] = field(default_factory=list)
    path_score: float = 0.0  # sum of r_total along the path from the root: orders a level's nodes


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
) -> SearchResult:
    """Search one episode; the backend is left in an arbitrary state afterwards.

    With ``renderer``, each expanded node's observation gets the image of its state just before the
    policy sees it (the backend itself then renders nothing: candidates need no images).
    """
    steps = search_steps(
        backend, episode, judge, cfg, renderer, level_batch=False, privileged=is_privileged(policy)
    )
    try:
        req = next(steps)
        while True:
            t0 = time.perf_counter()
            outs = [policy.sample(inp, req.k, req.temperature) for inp in req.inputs]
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
    level_batch: bool = True,
    privileged: bool = False,
) -> SearchSteps:
    """The search of one episode as a generator: it yields a :class:`SampleRequest` whenever it needs
    the policy, and returns the :class:`SearchResult`. A driver can so batch many episodes' requests.

    ``level_batch``: ask for every node of a level in one request (the nodes after a goal node of the
    level are then sampled for nothing); otherwise one request per node, as a one-episode search does.
    The search itself (order, budgets, scores, rows) is the same either way for the same samples.
    The backend is used only between requests, so one backend must serve one search at a time.
    ``privileged``: the policy is a privileged one (``is_privileged``), so its inputs carry the episode
    and the true state; others see the episode view and the observation only.
    """
    t_start = time.perf_counter()
    stats = SearchStats()
    clock = _Clock(stats)
    deadline = t_start + cfg.max_seconds

    obs = clock.timed("env_s", backend.reset, episode, cfg.seed)
    root = Node(
        id=0,
        depth=0,
        parent=None,
        via=None,
        snapshot=clock.timed("env_s", backend.snapshot),
        observation=dataclasses.replace(obs, step_index=0),
        state_text=clock.timed("env_s", backend.describe),
    )
    if cfg.skip_solved_start and clock.timed("env_s", backend.goal_satisfied):
        stats.total_s = time.perf_counter() - t_start
        return SearchResult(episode=episode, status="solved-at-start", path=[], stats=stats, root=root)
    next_id = 1
    frontier = [root]
    expanded: list[Node] = []
    seen: set[Any] = set()  # world keys of the nodes created so far
    root_key = getattr(_true_state_copy(backend), "key", None)
    if callable(root_key):
        seen.add(root_key())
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
                _node_input(backend, episode, node, renderer, clock, privileged=privileged) for node in todo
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
                inp = _node_input(backend, episode, node, renderer, clock, live=True, privileged=privileged)
                (outputs,) = yield SampleRequest([inp], cfg.k, cfg.temperature, stats)
            goal_node = _expand(backend, episode, outputs, node, cfg, clock, stats, pending)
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
            frontier.append(
                Node(
                    id=next_id,
                    depth=depth + 1,
                    parent=parent,
                    via=cand,
                    snapshot=cand.snapshot,
                    observation=cand.observation,  # type: ignore[arg-type]
                    state_text=cand.state_text or "",
                    history=[*parent.history, HistoryItem(step=cand.step, feedback=cand.feedback)],
                    path_score=parent.path_score + (cand.r_total or 0.0),
                )
            )
            next_id += 1
        for n in level:  # only expanded children keep their snapshots and (possibly image) observations
            for c in n.candidates:
                if not c.expanded:
                    c.snapshot = c.observation = None
        if not frontier:
            status = "exhausted"
            break

    stats.total_s = time.perf_counter() - t_start
    return SearchResult(episode=episode, status=status, path=path, stats=stats, root=root, nodes=expanded)


def _node_input(
    backend: Backend,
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
    clock.timed("env_s", backend.restore, node.snapshot)
    secret = None
    if privileged:  # only a privileged policy (expert-like) gets the episode's plan and the true state
        state = getattr(backend, "state", None) if live else clock.timed("env_s", _true_state_copy, backend)
        secret = Privileged(episode, state)
    return AgentInput(
        lane=0,
        episode=EpisodeView.of(episode),
        observation=node.observation,
        history=list(node.history),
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
    return not c.done and c.r_total is not None and c.r_total >= cfg.tau


def _expand(
    backend: Backend,
    episode: Episode,
    outputs: Sequence[PolicyOutput],
    node: Node,
    cfg: SearchConfig,
    clock: _Clock,
    stats: SearchStats,
    pending: list[tuple[Candidate, JudgeRequest]],
) -> Candidate | None:
    """Execute the node's sampled candidates; queue judge requests; return a successful `done`."""
    clock.timed("env_s", backend.restore, node.snapshot)
    before = clock.timed("env_s", _true_state_copy, backend)  # the oracle judge's "before"
    stats.samples += len(outputs)
    by_key: dict[str, Candidate] = {}
    words = tuple(node.observation.object_words)
    for out in outputs:
        step, error = resolve_step(out, words)
        key = normalize_step(step) if cfg.merge_identical else f"{len(node.candidates)}|{step}"
        if key in by_key:
            by_key[key].n_samples += 1
            continue
        cand = Candidate(index=len(node.candidates), step=step, raw=out.raw or out.step, error=error)
        by_key[key] = cand
        node.candidates.append(cand)
    stats.candidates += len(node.candidates)

    goal: Candidate | None = None
    for cand in node.candidates:
        clock.timed("env_s", backend.restore, node.snapshot)
        if is_done(cand.step):
            cand.done = True
            cand.scored_by = "goal"
            cand.executed = bool(clock.timed("env_s", backend.goal_satisfied))
            cand.feedback = "goal satisfied" if cand.executed else "goal not satisfied"
            cand.r_proc = 5.0 if cand.executed else 0.0
            cand.r_total = cfg.r_total(cand.r_proc, cand.executed)
            if cand.executed and goal is None:
                goal = cand
            continue
        res = clock.timed("env_s", backend.step, cand.step)
        cand.executed = bool(res.success)
        # The session's rule; before the first step there is no feedback to repeat, so the error shows.
        previous = node.history[-1].feedback if node.history else None
        cand.feedback = step_feedback(res, raised=res.raised, previous=previous, rules=_rules(backend))
        cand.state_text = clock.timed("env_s", backend.describe)
        cand.snapshot = clock.timed("env_s", backend.snapshot)
        cand.observation = dataclasses.replace(
            res.observation, feedback=cand.feedback, step_index=node.depth + 1
        )
        after = clock.timed("env_s", _true_state_copy, backend)
        world_key = getattr(after, "key", None)
        cand.world_key = world_key() if callable(world_key) else None
        if cfg.r_total(5.0, cand.executed) < cfg.tau:
            cand.scored_by = "unjudged"  # no judge score could lift it to tau (a failed step): save the call
            continue
        req = JudgeRequest(
            episode=episode,
            history=list(node.history),
            step=cand.step,
            executed=cand.executed,
            feedback=cand.feedback,
            state_text=cand.state_text,
            image=res.observation.image,
            privileged=Transition(before=before, after=after) if after is not None else None,
        )
        pending.append((cand, req))
    return goal


def _rules(backend: Backend) -> Rules:
    """The backend's rule flags (the symbolic backend has them; others run under the reference's)."""
    rules = getattr(backend, "rules", None)
    return rules if isinstance(rules, Rules) else Rules.resolve("reference")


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
