"""Fidelity of the symbolic world: replay the upstream expert plans and run the project's expert on it
(``votabench fidelity`` prints this report).

The upstream plans were validated in AI2-THOR by their authors, so every replay failure points at a
difference between our semantics and THOR's. Each plan is executed in full (then ``done``); a second
column counts success under the evaluator's 25-output limit, which 12 upstream plans exceed.

Two invariants are counted as well, so that a layout bug cannot hide behind a reached goal: episode-seeds
whose goal already holds at reset (ALFRED never starts an episode so; a policy saying ``done`` at once
would succeed), and upstream-plan steps that fail during replay (each step succeeded in THOR).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any, NamedTuple

from votabench.vocab import MAX_OUTPUTS

if TYPE_CHECKING:
    from votabench.data.models import Episode
    from votabench.runs.records import EpisodeRecord

# What ``--split`` accepts: the valid split is seen and unseen together.
SPLITS: dict[str, tuple[str, ...]] = {"seen": ("seen",), "unseen": ("unseen",), "valid": ("seen", "unseen")}


def select_episodes(split: str, limit: int | None = None) -> list[Episode]:
    """The episodes of ``split`` (a key of :data:`SPLITS`), the first ``limit`` of each split (None: all;
    ``limit`` is at least 1, as everywhere in votabench)."""
    from votabench.data import load_episodes

    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}: choose {', '.join(SPLITS)}")
    if limit is not None and (isinstance(limit, bool) or limit < 1):
        raise ValueError(f"limit must be an integer >= 1 (None: every episode), not {limit!r}")
    return [e for s in SPLITS[split] for e in load_episodes(s)[:limit]]


def sample_train(n: int) -> list[Episode]:
    """``n`` train episodes spread evenly over the split (-1: all of them; 0: none)."""
    from votabench.data import load_episodes

    if not n:
        return []
    all_train = load_episodes("train")
    return all_train if n < 0 else all_train[:: max(1, len(all_train) // n)][:n]


def _first_failed_step(rec: EpisodeRecord) -> str:
    for s in rec.steps:
        if s.kind != "done" and not s.success:
            return f"step {s.index + 1} {s.step!r} failed: {s.message}"
    return "every step succeeded"


def _execute(backend: Any, episode: Episode, plan: list[str], seed: int, rules: Any) -> _Executed:
    """Execute ``plan`` in full, then ``done``, through the session (:func:`votabench.loop.replay.replay`),
    with room for every step; the record, whether the goal held at reset and after the first
    :data:`MAX_OUTPUTS` outputs (None when the plan is not longer)."""
    from votabench.loop.replay import replay

    seen: dict[str, bool] = {}

    def at_reset(session: Any) -> None:
        seen["reset"] = bool(backend.goal_satisfied())

    def after(session: Any, stepped: Any) -> None:
        if stepped.record.index == MAX_OUTPUTS - 1 and stepped.record.kind != "done":
            seen["limit"] = bool(backend.goal_satisfied())

    rec = replay(
        backend,
        episode,
        [*plan, "done"],
        rules=rules,
        seed=seed,
        max_outputs=len(plan) + 1,
        on_reset=at_reset,
        on_step=after,
        strict=False,  # a plan whose first step raises ends there, as any episode does
    )
    return _Executed(rec, seen["reset"], seen.get("limit"))


class _Executed(NamedTuple):
    record: EpisodeRecord
    goal_at_reset: bool
    goal_at_limit: bool | None


def _rules_of(backend: Any) -> Any:
    return getattr(backend, "rules", "reference")


def replay_episode(backend: Any, episode: Episode, seed: int) -> dict[str, Any]:
    """Run the upstream plan; goal after the whole plan and after the first 25 outputs, whether the goal
    held at reset, and every plan step that failed."""
    x = _execute(backend, episode, list(episode.expert_plan), seed, _rules_of(backend))
    rec = x.record
    ok = rec.success
    failed_steps = [
        {"index": s.index + 1, "step": s.step, "message": s.message}
        for s in rec.steps
        if s.kind != "done" and not s.success
    ]
    out: dict[str, Any] = {
        "success": ok,
        "success_within_limit": ok if x.goal_at_limit is None else x.goal_at_limit,
        "length": len(episode.expert_plan),
        "goal_at_reset": x.goal_at_reset,
        "failed_steps": failed_steps,
    }
    if not ok:
        out["reason"] = f"goal not met ({'; '.join(rec.goal_failures)}); {_first_failed_step(rec)}"
    return out


def expert_episode(backend: Any, episode: Episode, seed: int) -> dict[str, Any]:
    """Plan with the project's expert from the initial state and execute the plan."""
    from votabench.world.expert import ExpertError, solve

    backend.reset(episode, seed)
    at_reset = backend.goal_satisfied()
    try:
        plan = solve(backend.state, episode)
    except ExpertError as e:
        return {"success": False, "length": None, "reason": str(e), "goal_at_reset": at_reset}
    rec = _execute(backend, episode, plan, seed, _rules_of(backend)).record
    out: dict[str, Any] = {"success": rec.success, "length": len(plan), "goal_at_reset": at_reset}
    if not rec.success:
        out["reason"] = f"goal not met ({'; '.join(rec.goal_failures)}); {_first_failed_step(rec)}"
    return out


def run_fidelity(
    episodes: list[Episode],
    seeds: Iterable[int],
    rules: str = "reference",
    train: list[Episode] | None = None,
    advance: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """The fidelity report as a dict (the ``--json`` shape)."""
    from votabench.backends.symbolic import SymbolicBackend

    seeds = list(seeds)
    be = SymbolicBackend(rules=rules, observation="none")
    failures: list[dict[str, Any]] = []
    rep: dict[str, Any] = {
        "n": 0,
        "success": 0,
        "within_limit": {"n": 0, "success": 0},
        "failed_steps": {"n": 0, "episodes": 0},
        "per_seed": {},
    }
    at_reset: dict[str, Any] = {"checked": 0, "n": 0, "cases": []}

    def check_reset(ep: Episode, seed: int, held: bool, split: str) -> int:
        at_reset["checked"] += 1
        if not held:
            return 0
        at_reset["n"] += 1
        at_reset["cases"].append({"episode": ep.id, "seed": seed, "split": split})
        failures.append(
            {
                "episode": ep.id,
                "seed": seed,
                "policy": "goal at reset",
                "reason": "the goal already holds before any step (saying `done` at once would succeed)",
            }
        )
        return 1

    exp: dict[str, Any] = {
        "n": 0,
        "success": 0,
        "n_lstar_le_25": 0,
        "success_lstar_le_25": 0,
        "n_compared": 0,
        "not_longer_than_lstar": 0,
        "per_seed": {},
    }
    for seed in seeds:
        r_ok = e_ok = n_reset = n_steps = 0
        for ep in episodes:
            r = replay_episode(be, ep, seed)
            n_reset += check_reset(ep, seed, r["goal_at_reset"], ep.split)
            if r["failed_steps"]:
                n_steps += len(r["failed_steps"])
                rep["failed_steps"]["n"] += len(r["failed_steps"])
                rep["failed_steps"]["episodes"] += 1
                steps = "; ".join(
                    f"step {f['index']} {f['step']!r}: {f['message']}" for f in r["failed_steps"]
                )
                failures.append(
                    {
                        "episode": ep.id,
                        "seed": seed,
                        "policy": "replay (step failed)",
                        "reason": f"{steps} (goal {'reached' if r['success'] else 'not reached'})",
                        "steps": r["failed_steps"],
                    }
                )
            rep["n"] += 1
            rep["success"] += r["success"]
            rep["within_limit"]["n"] += 1
            rep["within_limit"]["success"] += r["success_within_limit"]
            r_ok += r["success"]
            if not r["success"]:
                failures.append({"episode": ep.id, "seed": seed, "policy": "replay", "reason": r["reason"]})
            elif not r["success_within_limit"]:
                failures.append(
                    {
                        "episode": ep.id,
                        "seed": seed,
                        "policy": f"replay ({MAX_OUTPUTS}-output limit)",
                        "reason": f"the plan has {r['length']} steps, "
                        f"more than the {MAX_OUTPUTS}-output budget",
                    }
                )
            x = expert_episode(be, ep, seed)
            exp["n"] += 1
            exp["success"] += x["success"]
            e_ok += x["success"]
            lstar = ep.expert_length or 0
            if lstar <= MAX_OUTPUTS:
                exp["n_lstar_le_25"] += 1
                exp["success_lstar_le_25"] += x["success"]
            if x["success"] and lstar:
                exp["n_compared"] += 1
                exp["not_longer_than_lstar"] += x["length"] <= lstar
            if not x["success"]:
                failures.append({"episode": ep.id, "seed": seed, "policy": "expert", "reason": x["reason"]})
            if advance:
                advance(1)
        rep["per_seed"][str(seed)] = {
            "n": len(episodes),
            "success": r_ok,
            "goal_at_reset": n_reset,
            "failed_steps": n_steps,
        }
        exp["per_seed"][str(seed)] = {"n": len(episodes), "success": e_ok}
    out: dict[str, Any] = {
        "rules": be.rules.name(),
        "seeds": seeds,
        "n_episodes": len(episodes),
        "replay": rep,
        "expert": exp,
        "goal_at_reset": at_reset,
        "failures": failures,
    }
    if train:
        t_ok = t_reset = 0
        for ep in train:
            x = expert_episode(be, ep, seeds[0] if seeds else 0)
            t_reset += check_reset(ep, seeds[0] if seeds else 0, x["goal_at_reset"], "train")
            t_ok += x["success"]
            if not x["success"]:
                failures.append(
                    {
                        "episode": ep.id,
                        "seed": seeds[0] if seeds else 0,
                        "policy": "expert (train)",
                        "reason": x["reason"],
                    }
                )
            if advance:
                advance(1)
        out["expert_train"] = {"n": len(train), "success": t_ok, "goal_at_reset": t_reset}
    return out
