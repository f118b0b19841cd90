"""Build a submission from run directories (``votabench submit``): one run per split, same settings."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from votabench import __version__
from votabench.records import EpisodeRecord, RunManifest
from votabench.submission import (
    LEADERBOARD_SPLITS,
    MAX_SUBMISSION_BYTES,
    EpisodeSteps,
    Provenance,
    Score,
    SplitResult,
    Submission,
    SubmissionError,
)

# Manifest fields that must agree between the runs of one submission.
_SHARED = ("policy", "policy_args", "backend", "rules", "observation", "seed")


def read_run(run_dir: Path) -> tuple[RunManifest, list[EpisodeRecord]]:
    """The manifest and the (deduplicated, last-wins) episode records of a run directory."""
    mpath, epath = run_dir / "manifest.json", run_dir / "episodes.jsonl"
    if not mpath.is_file() or not epath.is_file():
        raise SubmissionError(f"{run_dir}: not a run directory (needs manifest.json and episodes.jsonl)")
    try:
        manifest = RunManifest.model_validate_json(mpath.read_text())
    except ValidationError as e:
        raise SubmissionError(
            f"{mpath}: not a valid run manifest ({e.error_count()} errors: {e.errors()[0]['msg']})"
        ) from None
    records: dict[str, EpisodeRecord] = {}
    try:
        text = epath.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        lineno = e.object[: e.start].count(b"\n") + 1
        raise SubmissionError(f"{epath}:{lineno}: not UTF-8 text (byte {e.object[e.start]:#04x})") from None
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = EpisodeRecord.model_validate_json(line)
        except ValidationError as e:
            raise SubmissionError(
                f"{epath}:{lineno}: not a valid episode record ({e.errors()[0]['msg']})"
            ) from None
        records[rec.episode_id] = rec
    return manifest, list(records.values())


def _split_result(
    split: str, manifest: RunManifest, records: list[EpisodeRecord], run_dir: Path
) -> SplitResult:
    from votabench import metrics
    from votabench.data import load_episodes

    episodes = load_episodes(split)
    have = {r.episode_id: r for r in records}
    missing = [e.id for e in episodes if e.id not in have]
    extra = sorted(set(have) - {e.id for e in episodes})
    if extra:
        raise SubmissionError(f"{run_dir}: {len(extra)} records are not {split} episodes (e.g. {extra[0]})")
    if missing:
        raise SubmissionError(
            f"{run_dir}: the run covers {len(have)} of the {len(episodes)} {split} episodes; a leaderboard "
            "row needs the whole split (run `votabench eval` without --limit/--types/--episodes, "
            "or --resume it)"
        )
    ordered = [have[e.id] for e in episodes]
    summary = metrics.summarize(ordered)
    _check_summary_file(run_dir, summary)

    def score(d: dict[str, Any]) -> Score:
        return Score(n=d["n"], n_success=d["n_success"], sr=d["sr"] or 0.0, pl=d["pl"] or 0.0)

    steps = [
        EpisodeSteps(
            id=r.episode_id,
            seed=r.seed,
            steps=[s.step for s in r.steps],
            success=r.success,
            policy_errors=[s.index for s in r.steps if s.policy_error],
            end=r.end_reason if r.end_reason in ("error", "timeout") else None,
        )
        for r in ordered
    ]
    return SplitResult(
        by_type={label: score(d) for label, d in summary["by_type"].items()},
        overall=score(
            {
                "n": summary["n_episodes"],
                "n_success": summary["n_success"],
                "sr": summary["sr"],
                "pl": summary["pl"],
            }
        ),
        n_invalid_outputs=summary["n_invalid_outputs"],
        n_crashed=summary["n_crashed"],
        episodes=steps,
    )


def _check_summary_file(run_dir: Path, summary: dict[str, Any]) -> None:
    # A summary.json that disagrees with the records means the run directory was edited or is stale.
    path = run_dir / "summary.json"
    if not path.is_file():
        return
    try:
        written = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise SubmissionError(f"{path}: not valid JSON ({e})") from None
    for key in ("n_episodes", "n_success"):
        if key in written and written[key] != summary[key]:
            raise SubmissionError(
                f"{path}: {key} = {written[key]}, but episodes.jsonl gives {summary[key]}; "
                "the run directory is inconsistent (rerun with --resume to rewrite summary.json)"
            )


def build_submission(
    run_dirs: Sequence[Path],
    *,
    name: str,
    label: str | None = None,
    model: str | None = None,
    method: str | None = None,
    base_model: str | None = None,
    notes: str | None = None,
    baseline: bool = False,
) -> Submission:
    """A ``reproduced`` submission from runs of the seen and/or unseen split with identical settings."""
    if not run_dirs:
        raise SubmissionError("give at least one run directory")
    runs = [(Path(d), *read_run(Path(d))) for d in run_dirs]
    first_dir, first, _ = runs[0]
    by_split: dict[str, SplitResult] = {}
    for run_dir, manifest, records in runs:
        if manifest.split not in LEADERBOARD_SPLITS:
            raise SubmissionError(
                f"{run_dir}: split {manifest.split!r}; the leaderboard has seen and unseen only"
            )
        if manifest.split in by_split:
            raise SubmissionError(f"{run_dir}: a second run of the {manifest.split} split")
        for key in _SHARED:
            a, b = getattr(first, key), getattr(manifest, key)
            if a != b:
                raise SubmissionError(
                    f"{run_dir}: {key} = {b!r}, but {first_dir} has {a!r}; one row, one setting"
                )
        by_split[manifest.split] = _split_result(manifest.split, manifest, records, run_dir)

    data: dict[str, str | int] = {
        k: v for k, v in first.data.items() if isinstance(v, str | int) and not isinstance(v, bool)
    }
    for _, manifest, _ in runs:
        if manifest.episodes_sha256:
            data[f"episodes_sha256.{manifest.split}"] = manifest.episodes_sha256
    args = first.policy_args
    settings: dict[str, Any] = {"observation": first.observation, "rules": first.rules}
    settings.update({k: v for k, v in sorted(args.items()) if isinstance(v, str | int | float | bool)})
    sub_model = model or str(args.get("model") or first.policy)
    return Submission(
        name=name,
        label=label or (sub_model if method is None else f"{sub_model} + {method}"),
        model=sub_model,
        method=method or str(args.get("prompt_mode") or first.policy),
        base_model=base_model,
        settings=settings,
        source="reproduced",
        baseline=baseline,
        provenance=Provenance(
            votabench_version=first.packages.get("votabench", __version__),
            git_commit=first.git_commit,
            data=data,
            backend=first.backend,
            rules=first.rules,
            observation=first.observation,
            rule_flags=rule_flags(first.rules),
            seed=first.seed,
            policy=first.policy,
            policy_args=args,
            packages=dict(first.packages),
            created_at=first.created_at,
        ),
        splits=dict(sorted(by_split.items(), key=lambda kv: LEADERBOARD_SPLITS.index(kv[0]))),
        notes=notes,
    )


def rule_flags(rules: str) -> dict[str, bool | int | float | str] | None:
    """The flags a rules spec resolves to now (None for a spec this votabench does not know)."""
    from votabench.world.rules import Rules

    try:
        return dict(Rules.resolve(rules).to_dict())
    except ValueError:
        return None


def write_submission(sub: Submission, path: Path, *, force: bool = False) -> int:
    """Write ``sub`` as canonical JSON; returns the size in bytes. Refuses oversize files and overwrites."""
    text = sub.dump_json()
    size = len(text.encode())
    if size > MAX_SUBMISSION_BYTES:
        raise SubmissionError(f"{path}: {size:,} bytes is over the {MAX_SUBMISSION_BYTES:,}-byte limit")
    if path.exists() and not force:
        raise SubmissionError(f"{path} exists; pass --force to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return size
