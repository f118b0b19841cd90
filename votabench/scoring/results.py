"""Run directories as pandas DataFrames, for analysis in a notebook.

    from votabench.scoring import results
    eps = results.episodes("runs/expert-seen")          # one row per episode
    eps.groupby("type_label").success.mean() * 100      # SR per type, as summary.json has it
    steps = results.steps("runs/expert-seen")           # one row per planner output

pandas comes with the ``analysis`` extra (``pip install 'votabench[analysis]'``) and is imported only
inside these functions, so ``import votabench`` stays light. Both read through :func:`votabench.runs.rundir.
read_run` (its policy for torn, damaged and duplicate lines applies; ``strict`` is passed on), and the
per-episode numbers come from :mod:`votabench.scoring.metrics`, the one home of the SR/PL rules: ``pl_weight``
is the episode's ``success · L*/max(L*, L)`` (None without an L*), so ``100 * pl_weight.mean()`` is PL;
``gc`` and ``plw_gc`` are the episode's GC and PLW-GC in [0, 1] (None in records without goal-condition
counts), so their means are the summary's GC and PLW-GC.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from votabench.errors import VotabenchError
from votabench.runs.rundir import read_run
from votabench.scoring import metrics

if TYPE_CHECKING:
    import pandas as pd

EPISODE_COLUMNS = (
    "run",
    "episode_id",
    "split",
    "task_type",
    "type_label",
    "scene",
    "seed",
    "success",
    "n_outputs",
    "L",
    "expert_length",
    "pl_weight",
    "goal_conditions_met",
    "goal_conditions_total",
    "gc",
    "plw_gc",
    "n_invalid",
    "end_reason",
    "crashed",
    "error",
    "first_step_invalid",
    "dropped_by_reference",
    "policy_s",
    "env_s",
    "total_s",
)
STEP_COLUMNS = (
    "run",
    "episode_id",
    "type_label",
    "index",
    "step",
    "raw",
    "kind",
    "success",
    "counted",
    "category",
    "message",
    "feedback",
    "reason",
    "policy_error",
    "policy_s",
    "prompt_tokens",
    "completion_tokens",
)


def _pandas() -> Any:
    try:
        import pandas
    except ImportError:
        raise VotabenchError(
            "votabench.scoring.results needs pandas: install the analysis extra (pip install "
            "'votabench[analysis]')"
        ) from None
    return pandas


def _tokens(meta: dict[str, Any]) -> tuple[int | None, int | None]:
    # OpenAI-compatible servers report {"usage": {...}}; the hf policy reports its own counts.
    usage = meta.get("usage")
    if not isinstance(usage, dict):
        usage = {}
    prompt = usage.get("prompt_tokens", meta.get("prompt_tokens"))
    completion = usage.get("completion_tokens", meta.get("new_tokens"))
    return (
        prompt if isinstance(prompt, int) else None,
        completion if isinstance(completion, int) else None,
    )


def episodes(run_dir: str | Path, *, strict: bool = True) -> pd.DataFrame:
    """One row per recorded episode (after de-duplication, in record order); columns
    :data:`EPISODE_COLUMNS`. ``run`` is the run directory's name, so frames of several runs concatenate."""
    pd = _pandas()
    run_dir = Path(run_dir)
    _, records, _ = read_run(run_dir, strict=strict)
    rows = []
    for r in records:
        rows.append(
            {
                "run": run_dir.name,
                "episode_id": r.episode_id,
                "split": r.split,
                "task_type": r.task_type,
                "type_label": metrics.type_label(r),
                "scene": r.scene,
                "seed": r.seed,
                "success": bool(r.success),
                "n_outputs": r.n_outputs,
                "L": metrics.path_length(r),
                "expert_length": metrics.expert_length(r),
                "pl_weight": metrics.episode_pl(r),
                "goal_conditions_met": r.goal_conditions_met,
                "goal_conditions_total": r.goal_conditions_total,
                "gc": metrics.episode_gc(r),
                "plw_gc": metrics.episode_plw_gc(r),
                "n_invalid": metrics.n_invalid_outputs(r),
                "end_reason": r.end_reason,
                "crashed": metrics.is_crashed(r),
                "error": r.error,
                "first_step_invalid": r.first_step_invalid,
                "dropped_by_reference": r.dropped_by_reference,
                "policy_s": r.timings.get("policy_s"),
                "env_s": r.timings.get("env_s"),
                "total_s": r.timings.get("total_s"),
            }
        )
    df = pd.DataFrame(rows, columns=list(EPISODE_COLUMNS))
    # Nullable integers: a train-split run has no L* (None), which must not turn the column into floats.
    for col in ("scene", "expert_length", "goal_conditions_met", "goal_conditions_total"):
        df[col] = df[col].astype("Int64")
    for col in ("pl_weight", "gc", "plw_gc"):
        df[col] = df[col].astype("float64")
    return df


def steps(run_dir: str | Path, *, strict: bool = True) -> pd.DataFrame:
    """One row per planner output of every recorded episode; columns :data:`STEP_COLUMNS`. ``tokens``
    come from the policy's metadata where it gives them (OpenAI ``usage``, the hf policy's counts)."""
    pd = _pandas()
    run_dir = Path(run_dir)
    _, records, _ = read_run(run_dir, strict=strict)
    rows = []
    for r in records:
        label = metrics.type_label(r)
        for s in r.steps:
            prompt_tokens, completion_tokens = _tokens(s.policy_meta)
            rows.append(
                {
                    "run": run_dir.name,
                    "episode_id": r.episode_id,
                    "type_label": label,
                    "index": s.index,
                    "step": s.step,
                    "raw": s.raw,
                    "kind": s.kind,
                    "success": s.success,
                    "counted": s.counted,
                    "category": s.category,
                    "message": s.message,
                    "feedback": s.feedback,
                    "reason": s.reason,
                    "policy_error": s.policy_error,
                    "policy_s": s.policy_s,
                    "prompt_tokens": prompt_tokens,
                    "completion_tokens": completion_tokens,
                }
            )
    df = pd.DataFrame(rows, columns=list(STEP_COLUMNS))
    for col in ("prompt_tokens", "completion_tokens"):
        df[col] = df[col].astype("Int64")
    df["policy_s"] = df["policy_s"].astype("float64")
    return df
