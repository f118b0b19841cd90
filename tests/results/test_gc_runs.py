"""GC and PLW-GC on real runs: a planner that solves nothing (SR 0) shows its progress in GC, `compare`
gives GC its paired intervals, and runs recorded before votabench counted goal conditions still load,
with GC absent (never 0)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from pathlib import Path

import pytest
from results_helpers import assert_frames_match_summary, make_run

from votabench.data import load_episodes
from votabench.policies.base import AgentInput, PolicyOutput
from votabench.registry import backends
from votabench.runs.rundir import read_run
from votabench.scoring import compare as cmp
from votabench.scoring import metrics, results
from votabench.vocab import DONE

TYPES = ["Heat & Place", "Cool & Place"]
LIMIT = 40


class AllButLast:
    """Replays the upstream plan up to its last ``put down`` (the final placement), then says done: the
    object is heated or cooled and held, never placed, so no episode succeeds but conditions are met."""

    name = "all-but-last"
    privileged = True

    def reset(self, episodes: Sequence[object]) -> None:
        return None

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        out = []
        for inp in inputs:
            assert inp.privileged is not None
            plan, i = inp.privileged.episode.expert_plan, len(inp.history)
            last_put = max(k for k, step in enumerate(plan) if step.startswith("put down"))
            plan = plan[:last_put]
            out.append(PolicyOutput(step=plan[i] if i < len(plan) else DONE))
        return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("gc")
    cfg = {"types": TYPES, "limit": LIMIT}
    return {
        "partial": make_run(base / "partial", "all-but-last", AllButLast(), **cfg),
        "random": make_run(base / "random", "random", **cfg),
        "expert": make_run(base / "expert", "expert", **cfg),
    }


def start_gc(run: Path) -> float:
    """The GC of saying ``done`` at once: the conditions that already hold at the start, in percent."""
    _, records, _ = read_run(run)
    index = {e.id: e for e in load_episodes("seen")}
    be = backends.create("symbolic", rules="reference", observation="none")
    shares = []
    for r in records:
        be.reset(index[r.episode_id], r.seed)
        report = be.goal_report()
        shares.append(report.n_met / len(report.conditions))
    return 100 * sum(shares) / len(shares)


def summary(run: Path) -> dict[str, object]:
    data: dict[str, object] = json.loads((run / "summary.json").read_text())
    return data


def test_an_sr_zero_run_shows_its_progress_in_gc(runs: dict[str, Path]) -> None:
    s = summary(runs["partial"])
    assert s["n_episodes"] == LIMIT and s["sr"] == 0.0 and s["pl"] == 0.0
    gc, floor = s["gc"], start_gc(runs["partial"])
    assert isinstance(gc, float) and gc > floor + 30  # far above what held at the start
    assert 0 < s["plw_gc"] <= gc  # type: ignore[operator]
    # every episode met its "heated/cooled" condition, none all of them
    eps = results.episodes(runs["partial"])
    assert (eps.goal_conditions_met >= 1).all() and (
        eps.goal_conditions_met < eps.goal_conditions_total
    ).all()
    assert_frames_match_summary(runs["partial"])


def test_expert_is_100_and_random_is_the_start_state(runs: dict[str, Path]) -> None:
    e = summary(runs["expert"])
    assert (e["sr"], e["gc"], e["plw_gc"]) == (100.0, 100.0, 100.0)
    r = summary(runs["random"])
    assert r["sr"] == 0.0 and r["gc"] is not None and r["gc"] <= start_gc(runs["random"]) + 5  # type: ignore[operator]


def test_compare_gives_gc_paired_intervals(runs: dict[str, Path]) -> None:
    groups = [cmp.load_group(n, [runs[n]]) for n in ("random", "partial")]
    res = cmp.compare(groups, resamples=2000)
    overall = {r["label"]: r for r in res["rows"]}["Overall"]
    assert overall["n_gc"] == LIMIT
    (d,) = overall["differences"]
    assert d["sr"] == 0.0 and d["sr_interval"] == [0.0, 0.0]  # SR cannot tell them apart
    # GC can: the difference is the mean of the per-episode GC differences, and its interval excludes 0
    per_ep = [[metrics.episode_gc(g.records[0][eid]) for eid in groups[0].records[0]] for g in groups]
    want = 100 * (sum(per_ep[1]) - sum(per_ep[0])) / LIMIT  # type: ignore[arg-type]
    assert d["gc"] == pytest.approx(want)
    lo, hi = d["gc_interval"]
    assert 0 < lo <= d["gc"] <= hi
    assert d["plw_gc_interval"][0] > 0
    md = cmp.markdown(res)
    assert "| type | n | random SR | random PL | random GC | random PLW-GC | partial SR |" in md
    assert "| ΔPLW-GC | 95% interval |" in md


def strip_counts(src: Path, dst: Path) -> Path:
    """A copy of a run as a votabench before goal-condition counts wrote it (schema 2, no counts)."""
    shutil.copytree(src, dst)
    lines = []
    for line in (dst / "episodes.jsonl").read_text().splitlines():
        rec = json.loads(line)
        del rec["goal_conditions_met"], rec["goal_conditions_total"]
        lines.append(json.dumps(rec))
    (dst / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    s = summary(dst)
    for key in ("gc", "plw_gc", "n_without_goal_conditions"):
        s.pop(key)
    for t in s["by_type"].values():  # type: ignore[attr-defined]
        t.pop("gc"), t.pop("plw_gc")
    (dst / "summary.json").write_text(json.dumps(s))
    return dst


def test_an_older_run_loads_with_gc_absent_and_compares_without_it(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    old = strip_counts(runs["random"], tmp_path / "old-random")
    _, records, problems = read_run(old)
    assert problems == [] and len(records) == LIMIT
    assert all(r.goal_conditions_met is None for r in records)
    s = metrics.summarize(records)
    assert s["gc"] is None and s["plw_gc"] is None and s["n_without_goal_conditions"] == LIMIT
    eps = results.episodes(old)
    assert eps.gc.isna().all() and eps.goal_conditions_total.isna().all()
    assert_frames_match_summary(old)
    # compared with a new run: GC is left out (no episode has counts in both), SR/PL unchanged
    new = cmp.compare([cmp.load_group(n, [p]) for n, p in (("old", old), ("partial", runs["partial"]))])
    ref = cmp.compare([cmp.load_group(n, [runs[n]]) for n in ("random", "partial")])
    for a, b in zip(new["rows"], ref["rows"], strict=True):
        assert a["n_gc"] == 0 and a["differences"][0]["gc"] is None
        for key in ("sr", "sr_interval", "pl", "pl_interval"):  # GC draws after SR and PL
            assert a["differences"][0][key] == b["differences"][0][key], (a["label"], key)
    assert "GC" not in cmp.markdown(new)


def test_groups_of_seeds_give_gc_the_trial_clustered_interval_and_the_t_interval(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    # seeds paired by order: random with partial, expert with partial
    spec = (("A", ("random", "expert")), ("B", ("partial", "partial")))
    res = cmp.compare([cmp.load_group(n, [runs[k] for k in ks]) for n, ks in spec], resamples=500)
    assert res["paired_by"] == "order"
    overall = {r["label"]: r for r in res["rows"]}["Overall"]
    assert (overall["n_gc"], overall["n_plw_gc"]) == (LIMIT, LIMIT)

    def gc_of(run: str) -> float:
        _, records, _ = read_run(runs[run])
        return 100 * sum(metrics.episode_gc(r) or 0.0 for r in records) / len(records)

    (d,) = overall["differences"]
    per_seed = [gc_of("partial") - gc_of("random"), gc_of("partial") - gc_of("expert")]
    assert d["gc_per_seed"] == pytest.approx(per_seed) and d["gc"] == pytest.approx(sum(per_seed) / 2)
    assert d["gc_t_interval"] == pytest.approx(list(cmp.t_interval(d["gc_per_seed"])))
    lo, hi = d["gc_interval"]
    assert lo <= d["gc"] <= hi and d["plw_gc_per_seed"][1] < 0  # partial's PLW-GC is below the expert's
    b = overall["groups"]["B"]["gc"]
    assert b["std"] == 0.0 and b["per_seed"] == pytest.approx([gc_of("partial")] * 2)
    assert "| ΔGC | 95% interval (trials) | 95% t-interval (seeds) | per seed |" in cmp.markdown(res)
    # the same runs without counts: no GC, and SR's and PL's cells and differences are the same
    old = {k: strip_counts(runs[k], tmp_path / k) for k in ("random", "expert", "partial")}
    res_old = cmp.compare([cmp.load_group(n, [old[k] for k in ks]) for n, ks in spec], resamples=500)
    for a, b_row in zip(res_old["rows"], res["rows"], strict=True):
        assert a["n_gc"] == 0 and a["differences"][0]["gc"] is None and a["groups"]["A"]["gc"]["mean"] is None
        for g in ("A", "B"):
            assert {k: a["groups"][g][k] for k in ("sr", "pl")} == {
                k: b_row["groups"][g][k] for k in ("sr", "pl")
            }
        for key in ("sr", "sr_interval", "sr_t_interval", "pl", "pl_interval", "pl_t_interval"):
            assert a["differences"][0][key] == b_row["differences"][0][key], (a["label"], key)
    assert "GC" not in cmp.markdown(res_old)
