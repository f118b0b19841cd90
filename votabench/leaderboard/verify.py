"""Re-execute a reproduced submission's planner outputs and recompute its scores.

Each episode's recorded outputs are fed, in order, to :class:`votabench.loop.session.EpisodeSession` (the one
implementation of the evaluator's loop rules) on the symbolic backend with the submission's rules and the
episode's seed; SR and PL, and GC and PLW-GC, are recomputed with :func:`votabench.scoring.metrics.summarize`.
Any difference from the submitted numbers, per episode, per type or overall, is reported with both values.
A row's GC is never taken on trust: a claimed GC must equal the re-executed one, and the re-executed GC is
what verify reports (``VerifyResult.recomputed``) whether the row claims one or not.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from votabench.leaderboard.checks import OVERALL
from votabench.leaderboard.submission import EpisodeSteps, Score, SplitResult, Submission
from votabench.loop.replay import ReplayError
from votabench.runs.records import EpisodeRecord

EXACT = 1e-9


@dataclass
class VerifyResult:
    name: str
    differences: list[str] = field(default_factory=list)
    recomputed: dict[str, dict[str, Any]] = field(default_factory=dict)  # split -> metrics.summarize output
    n_episodes: int = 0

    @property
    def ok(self) -> bool:
        return not self.differences


class VerifyError(Exception):
    """The submission cannot be re-executed at all (reported row, other backend, other data)."""


def replay_episode(
    backend: Any, episode: Any, ep: EpisodeSteps, rules: str, seed: int | None = None
) -> EpisodeRecord:
    """Feed ``ep``'s outputs to a fresh session (layout ``seed``, default the episode's); the record."""
    from votabench.loop.replay import replay
    from votabench.policies.base import PolicyOutput

    flagged = set(ep.policy_errors)
    outputs = [
        PolicyOutput(step=text, error="recorded policy error" if i in flagged else None)
        for i, text in enumerate(ep.steps)
    ]
    end = ep.end
    if end == "parser_crash":
        # The reference's parser raised on the last output (what the session flags, from the answer or
        # the policy's own parse); the rules then end the episode there, or the replay says they do not.
        if not outputs:
            raise ReplayError("the sequence is marked as ended by the parser, but it has no outputs")
        outputs[-1].meta["reference_parser_crash"] = True
        end = None
    return replay(backend, episode, outputs, rules=rules, seed=ep.seed if seed is None else seed, end=end)


# A model row whose sequences are a privileged built-in's (expert, replay) on this share of its episodes,
# and on at least MIN_TWINS of them, is a privileged run, whatever it is named.
TWIN_SHARE = 0.9
MIN_TWINS = 10


def registered_privilege(policy: str) -> tuple[bool, str] | None:
    """(whether it is privileged, its target) for a policy this installation registers (a built-in or a
    plugin's entry point), named by its registry name or its ``module:Class`` target; None for any
    other name. Nothing a submission names is imported: only the registry's own targets are."""
    from votabench.policies.base import is_privileged
    from votabench.registry import policies

    names = policies.names()
    name = policy if policy in names else next((n for n in names if policies.spec(n) == policy), None)
    if name is None:
        return None
    try:
        factory = policies.get(name)
    except Exception:  # a plugin whose extra is not installed here: nothing to tell from
        return None
    return is_privileged(factory), policies.spec(name) or name


def privilege_differences(sub: Submission) -> list[str]:
    """What the recorded privilege of ``sub`` contradicts: the schema's rule (only baselines), and the
    class of the policy it names where this installation registers that policy."""
    prov = sub.provenance
    assert prov is not None
    out = []
    if prov.privileged and not sub.baseline:  # the schema refuses this; a hand-built object may not
        out.append(f"provenance.privileged: policy {prov.policy!r} was privileged; only a baseline may be")
    found = registered_privilege(prov.policy)
    if found is not None and found[0] != prov.privileged:
        said = "declares" if found[0] else "does not declare"
        out.append(
            f"provenance.privileged is {str(prov.privileged).lower()}, but policy {prov.policy!r} "
            f"({found[1]}) {said} privileged = True"
        )
        if found[0] and not sub.baseline:
            out.append(f"policy {prov.policy!r} is privileged: its row can only be a baseline")
    return out


def expert_outputs(split: str, ids: list[str], rules: str, seed: int) -> dict[str, list[str]]:
    """Episode id -> the step texts the ``expert`` policy gives on the episodes ``ids`` under ``rules``
    and layout ``seed`` (an in-memory run: nothing is written)."""
    from votabench.runner import RunConfig, Runner

    cfg = RunConfig(policy="expert", split=split, episodes=ids, rules=rules, seed=seed, observation="none")
    runner = Runner(cfg, None, progress=False)
    runner.run()
    return {r.episode_id: [s.step for s in r.steps] for r in runner.records}


def twin_differences(
    split: str, episodes: list[EpisodeSteps], index: Mapping[str, Any], rules: str, seed: int
) -> list[str]:
    """A model row whose sequences are a privileged built-in's on most of its episodes (the expert's, or
    the upstream plans that replay feeds) was produced with privileged inputs, whatever its provenance
    says. The expert's outputs are recomputed; replay's need no run: it says the plan, then ``done``, so
    a replayed sequence (one that ends its episode, as verify checks) of those words is replay's own."""
    from votabench.vocab import DONE

    unique = list(dict.fromkeys(ep.id for ep in episodes))
    if len(unique) < MIN_TWINS:
        return []
    by_expert = expert_outputs(split, unique, rules, seed)

    def same_as(name: str, ep: EpisodeSteps) -> bool:
        if name == "expert":
            return by_expert.get(ep.id) == ep.steps
        plan: list[str] = index[ep.id].expert_plan
        return ep.steps == [*plan, DONE][: len(ep.steps)]

    out = []
    for name in ("expert", "replay"):
        same = sum(1 for ep in episodes if ep.steps and same_as(name, ep))
        if same >= MIN_TWINS and same >= TWIN_SHARE * len(episodes):
            out.append(
                f"{split}: {same} of {len(episodes)} episodes repeat the outputs of the privileged "
                f"{name!r} policy exactly (it is given the expert plan or the true state): a privileged "
                "run is a baseline, not a model row"
            )
    return out


def _fmt(x: float | None) -> str:
    return "–" if x is None else f"{x:.4f}"


def _compare_score(where: str, sub: Score, got: Mapping[str, Any], out: list[str]) -> None:
    if sub.n != got["n"]:
        out.append(f"{where}: submitted n = {sub.n}, re-executed n = {got['n']}")
    if sub.n_success is not None and sub.n_success != got["n_success"]:
        out.append(f"{where}: submitted n_success = {sub.n_success}, re-executed {got['n_success']}")
    for metric in ("sr", "pl", "gc", "plw_gc"):
        want, have = getattr(sub, metric), got[metric]
        if want is None:  # GC is optional in a row (rows submitted before it); SR and PL never are
            continue
        have = 0.0 if have is None and got["n"] == 0 else have
        if have is None or not math.isclose(want, have, rel_tol=0.0, abs_tol=EXACT):
            name = metric.upper().replace("_", "-")
            out.append(f"{where} {name}: submitted {_fmt(want)}, re-executed {_fmt(have)}")


def compare_split(split: str, result: SplitResult, summary: Mapping[str, Any], out: list[str]) -> None:
    """Differences between a split's submitted scores and ``metrics.summarize`` of its re-execution."""
    for label, sc in result.by_type.items():
        _compare_score(f"{split} {label}", sc, summary["by_type"][label], out)
    overall = {
        "n": summary["n_episodes"],
        "n_success": summary["n_success"],
        "sr": summary["sr"],
        "pl": summary["pl"],
        "gc": summary["gc"],
        "plw_gc": summary["plw_gc"],
    }
    _compare_score(f"{split} {OVERALL}", result.overall, overall, out)
    for key in ("n_invalid_outputs", "n_crashed"):
        want = getattr(result, key)
        if want is not None and want != summary[key]:
            out.append(f"{split} {key}: submitted {want}, re-executed {summary[key]}")


def _episode_story(rec: EpisodeRecord) -> str:
    bad = next((s for s in rec.steps if s.kind != "done" and not s.success), None)
    parts = [f"ended by {rec.end_reason} after {rec.n_outputs} outputs"]
    if bad is not None:
        parts.append(f"step {bad.index + 1} {bad.step!r} failed: {bad.message or bad.kind}")
    if rec.goal_failures:
        parts.append("goal: " + "; ".join(rec.goal_failures[:2]))
    return ", ".join(parts)


def verify(
    sub: Submission,
    *,
    make_backend: Callable[[str], Any] | None = None,
    on_episode: Callable[[], None] | None = None,
    max_listed: int = 10,
) -> VerifyResult:
    """Re-execute every recorded episode of ``sub`` and compare. Raises ``VerifyError`` if it cannot."""
    from votabench.data import load_episodes
    from votabench.data.sources import UPSTREAM_COMMIT, sources_digest
    from votabench.runs.records import episodes_digest
    from votabench.scoring import metrics

    if sub.source != "reproduced":
        raise VerifyError(f"{sub.name} is a reported row: it carries no planner outputs to re-execute")
    prov = sub.provenance
    assert prov is not None  # the schema requires it for reproduced rows
    if prov.backend != "symbolic":
        raise VerifyError(
            f"{sub.name} was produced on the {prov.backend!r} backend; verify re-executes on 'symbolic' only"
        )
    # Every recorded hash is checked (the schema requires them): the sources and upstream commit here,
    # then each split's episodes below.
    digest = prov.data.get("sources_digest")
    if digest != sources_digest():
        raise VerifyError(
            f"{sub.name} was produced from data with sources digest {digest}, this votabench pins "
            f"{sources_digest()}: the episodes differ, so its scores cannot be re-executed here"
        )
    upstream = prov.data.get("upstream_commit")
    if upstream != UPSTREAM_COMMIT:
        raise VerifyError(
            f"{sub.name} was produced from upstream commit {upstream}, this votabench pins "
            f"{UPSTREAM_COMMIT}: its scores cannot be re-executed here"
        )
    if make_backend is None:
        from votabench.registry import backends

        def make_backend(rules: str) -> Any:
            return backends.create("symbolic", rules=rules, observation="none")

    res = VerifyResult(sub.name)
    if prov.rule_flags is not None:
        from votabench.leaderboard.submit import rule_flags
        from votabench.world.rules import FLAGS_RETIRED, FLAGS_SINCE

        now = rule_flags(prov.rules) or {}
        for flag in sorted((set(prov.rule_flags) | set(now)) - set(FLAGS_RETIRED)):
            was = prov.rule_flags.get(flag, FLAGS_SINCE.get(flag, "(absent)"))  # a later flag: its old value
            is_ = now.get(flag, "(absent)")
            if was != is_:
                res.differences.append(
                    f"rules {prov.rules!r}: {flag} was {was!r} when the row was produced, is {is_!r} now"
                )
    res.differences += privilege_differences(sub)
    try:
        backend = make_backend(prov.rules)
    except (ValueError, KeyError, TypeError) as e:
        raise VerifyError(
            f"{sub.name}: cannot build the symbolic backend with rules {prov.rules!r}: {e}"
        ) from None
    for split, result in sub.splits.items():
        index = {e.id: e for e in load_episodes(split)}
        submitted = {ep.id for ep in result.episodes or ()}
        recorded, here = (
            prov.data.get(f"episodes_sha256.{split}"),
            episodes_digest([e for e in index.values() if e.id in submitted]),
        )
        if recorded != here:
            res.differences.append(
                f"{split}: provenance.data episodes_sha256.{split} is {str(recorded)[:16]}…, the {split} "
                f"episodes here hash to {here[:16]}…"
            )
        records: list[EpisodeRecord] = []
        mismatched: list[str] = []
        replayed: set[str] = set()
        for ep in result.episodes or ():
            try:
                episode = index.get(ep.id)
                if episode is None:
                    res.differences.append(f"{split}: episode {ep.id!r} is not in the {split} split")
                    continue
                if ep.id in replayed:  # scores count an episode once (the last record would win)
                    res.differences.append(f"{split}: episode {ep.id} appears more than once")
                    continue
                replayed.add(ep.id)
                if ep.seed != prov.seed:  # the schema refuses this; the row's seed is what is replayed
                    res.differences.append(
                        f"{split} episode {ep.id}: recorded seed {ep.seed}, the row's seed is {prov.seed}"
                    )
                rec = replay_episode(backend, episode, ep, prov.rules, seed=prov.seed)
            except ReplayError as e:
                res.differences.append(f"{split} episode {ep.id}: {e}")
                continue
            except Exception as e:  # a simulator bug must not hide the other episodes' results
                res.differences.append(
                    f"{split} episode {ep.id}: re-execution raised {type(e).__name__}: {e}"
                )
                continue
            finally:
                if on_episode is not None:
                    on_episode()
            records.append(rec)
            res.n_episodes += 1
            if ep.success is not None and ep.success != rec.success:
                mismatched.append(
                    f"{split} episode {ep.id}: submitted success={ep.success}, re-executed "
                    f"success={rec.success} ({_episode_story(rec)})"
                )
        res.differences += mismatched[:max_listed]
        if len(mismatched) > max_listed:
            res.differences.append(f"{split}: ... and {len(mismatched) - max_listed} more episodes differ")
        done = {r.episode_id for r in records}
        missing = [i for i in index if i not in done and (i in submitted or not sub.partial)]
        if missing:
            total = len(submitted) if sub.partial else len(index)
            res.differences.append(f"{split}: {len(missing)} of {total} episodes were not re-executed")
        if not sub.baseline and result.episodes:
            try:
                known = [ep for ep in result.episodes if ep.id in index]
                res.differences += twin_differences(split, known, index, prov.rules, prov.seed)
            except Exception as e:  # cannot run the expert here (a rules spec it cannot start under): say so
                res.differences.append(
                    f"{split}: cannot recompute the privileged policies' outputs to compare: "
                    f"{type(e).__name__}: {e}"
                )
        summary = metrics.summarize(records)
        res.recomputed[split] = summary
        compare_split(split, result, summary, res.differences)
    return res


def count_episodes(subs: Iterable[Submission]) -> int:
    return sum(len(r.episodes or ()) for s in subs for r in s.splits.values())
