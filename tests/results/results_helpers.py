"""Helpers for the results/compare tests: the frames-vs-summary check and small runs to check it on.

``assert_frames_match_summary(run_dir)`` works on any run directory the runner wrote; another test can
call it on the runs it makes (``from results_helpers import assert_frames_match_summary`` from a test in
tests/results, or import this file by path).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from votabench.data.models import LABEL_ORDER
from votabench.policies.base import AgentInput, PolicyOutput
from votabench.policies.builtin import ReplayPolicy
from votabench.runner import RunConfig, Runner
from votabench.runs.rundir import read_run, read_summary
from votabench.scoring.results import episodes, steps


def _close(a: float | None, b: float | None) -> bool:
    # PL is a sum of floats: summary.json adds them one by one, pandas' groupby sum is compensated, so the
    # last bits may differ; every count, SR and mean L is compared exactly.
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)


def _pl(total: float, n: int) -> float | None:
    return 100.0 * total / n if n else None


def assert_frames_match_summary(run_dir: Path) -> None:
    """``groupby`` on ``results.episodes``/``results.steps`` gives the numbers of ``summary.json``."""
    written = read_summary(run_dir)
    assert written is not None, f"{run_dir} has no summary.json"
    summary = written.model_dump()
    eps, st = episodes(run_dir), steps(run_dir)
    _, _, problems = read_run(run_dir)
    assert summary["n_duplicate_records"] == sum(p.kind == "duplicate" for p in problems)

    # Overall
    n, k = len(eps), int(eps.success.sum())
    assert (summary["n_episodes"], summary["n_success"]) == (n, k)
    assert summary["sr"] == (100.0 * k / n if n else None)
    with_l_star = eps[eps.expert_length.notna()]
    assert _close(summary["pl"], _pl(float(with_l_star.pl_weight.sum()), len(with_l_star)))
    assert summary["n_invalid_outputs"] == int(eps.n_invalid.sum())
    assert summary["n_crashed"] == int(eps.crashed.sum())
    assert summary["mean_steps"] == (int(eps.L.sum()) / n if n else None)
    assert summary["n_without_expert_length"] == int(eps.expert_length.isna().sum())
    # GC over the episodes with goal-condition counts, PLW-GC over those with an L* too
    if "n_without_goal_conditions" in written.model_fields_set:  # a summary.json before GC lacks it
        assert summary["n_without_goal_conditions"] == int(eps.gc.isna().sum())
    assert _close(summary["gc"], _pl(float(eps.gc.sum()), int(eps.gc.notna().sum())))
    assert _close(summary["plw_gc"], _pl(float(eps.plw_gc.sum()), int(eps.plw_gc.notna().sum())))

    # Per type: every label is in summary.json (n == 0 where the run has none)
    by_type = eps.groupby("type_label").agg(
        n=("success", "size"),
        n_success=("success", "sum"),
        L=("L", "sum"),
        n_invalid=("n_invalid", "sum"),
        n_crashed=("crashed", "sum"),
    )
    pl = with_l_star.groupby("type_label").agg(total=("pl_weight", "sum"), n=("pl_weight", "size"))
    gc = eps.groupby("type_label").agg(
        gc=("gc", "sum"), n_gc=("gc", "count"), plw=("plw_gc", "sum"), n_plw=("plw_gc", "count")
    )
    assert set(by_type.index) <= set(summary["by_type"]) == set(LABEL_ORDER)
    for label, t in summary["by_type"].items():
        if label not in by_type.index:
            assert t["n"] == 0 and t["sr"] is None and t["pl"] is None, (label, t)
            continue
        g = by_type.loc[label]
        tn, tk = int(g.n), int(g.n_success)
        assert (t["n"], t["n_success"]) == (tn, tk), label
        assert t["sr"] == 100.0 * tk / tn, label
        p = pl.loc[label] if label in pl.index else None
        assert _close(t["pl"], None if p is None else _pl(float(p.total), int(p.n))), label
        assert t["n_invalid_outputs"] == int(g.n_invalid), label
        assert t["n_crashed"] == int(g.n_crashed), label
        c = gc.loc[label]
        assert _close(t["gc"], _pl(float(c.gc), int(c.n_gc))), label
        assert _close(t["plw_gc"], _pl(float(c.plw), int(c.n_plw))), label
        assert t["mean_steps"] == int(g.L) / tn, label

    # Steps: one row per planner output; L counts the counted ones, n_invalid the invalid ones
    per_ep = eps.set_index("episode_id")
    assert len(st) == int(eps.n_outputs.sum())
    outputs = st.groupby("episode_id").size().reindex(per_ep.index, fill_value=0)
    assert (outputs == per_ep.n_outputs).all()
    counted = st[st.counted].groupby("episode_id").size().reindex(per_ep.index, fill_value=0)
    assert (counted == per_ep.L).all()
    invalid = st[st.kind == "invalid"].groupby("episode_id").size().reindex(per_ep.index, fill_value=0)
    assert (invalid == per_ep.n_invalid).all()


def make_run(out: Path, policy: str = "expert", policy_obj: Any = None, **cfg: Any) -> Path:
    """A run directory written by the real runner (in this process: fast)."""
    cfg.setdefault("split", "seen")
    cfg.setdefault("lanes", 8)
    Runner(RunConfig(policy=policy, **cfg), out, progress=False, policy=policy_obj).run()
    return out


def _bucket(episode_id: str) -> int:
    return zlib.crc32(episode_id.encode()) % 6


class Flaky(ReplayPolicy):
    """Replays the upstream plan, but raises on some episodes' third step (a crashed episode) and gives an
    unparsable output at some episodes' second step (an invalid output); reports token counts."""

    name = "flaky"

    def act(self, inputs: Sequence[AgentInput]) -> list[PolicyOutput]:
        for inp in inputs:
            if _bucket(inp.episode.id) == 0 and len(inp.history) == 2:
                raise RuntimeError(f"flaky: {inp.episode.id}")
        out = []
        for inp, o in zip(inputs, super().act(inputs), strict=True):
            usage = {"usage": {"prompt_tokens": 100 + len(inp.history), "completion_tokens": 7}}
            if _bucket(inp.episode.id) == 1 and len(inp.history) == 1:
                out.append(PolicyOutput(step="", raw="???", meta=usage, error="unparsable output"))
            else:
                out.append(PolicyOutput(step=o.step, raw=o.raw, meta={**o.meta, **usage}, error=o.error))
        return out
