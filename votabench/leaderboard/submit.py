"""Build a submission from run directories (``votabench submit``): one run per split, same settings.

What the runs' manifests hold is not all published: only an allow-list of policy options (model,
temperature, ...; URLs with their user-info and query values redacted) goes into the public provenance,
and the names of the others are listed as withheld. A run that is partial (interrupted, or fewer recorded
episodes than selected or than its split) is refused unless ``allow_partial``; then the row is marked.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from votabench._version import __version__
from votabench.leaderboard.submission import (
    LEADERBOARD_SPLITS,
    MAX_SUBMISSION_BYTES,
    EpisodeSteps,
    LeaderboardSplit,
    Provenance,
    Score,
    SplitResult,
    Submission,
    SubmissionError,
    _format_errors,
    is_leaderboard_split,
)
from votabench.runs import rundir
from votabench.runs.records import EpisodeRecord, RunManifest, episodes_digest, scrub_secrets
from votabench.runs.redact import scrub_text
from votabench.wording import opt

# Manifest fields that must agree between the runs of one submission.
_SHARED = ("policy", "policy_args", "backend", "rules", "observation", "seed")

# Policy options that may be published: what decides the outputs, never where they came from (base_url),
# credentials (api_key_env), or free text that may hold anything (system_prompt, extra_body, template).
PUBLIC_OPTIONS = frozenset(
    {
        "model",
        "temperature",
        "top_p",
        "top_k",
        "max_tokens",
        "prompt_mode",
        "observation",
        "concurrency",
        "batch_size",
        "parse_retries",
        "send_image",
        "image_format",
        "dtype",
        "seed",
        "p_done",
        "noise",
        "replan",
    }
)
_OPTION_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_.-]{0,63}")
_NOT_ONE_LINE = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def public_policy_args(args: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """(the options that may be published, the names of those withheld), both sorted by name."""
    key_env = args.get("api_key_env")
    env_names = {"OPENAI_API_KEY", *([key_env] if isinstance(key_env, str) else [])}
    keys = [v for v in (os.environ.get(n) for n in env_names) if v and len(v) >= 8]
    public: dict[str, Any] = {}
    withheld: list[str] = []
    for k, v in sorted(args.items(), key=lambda kv: str(kv[0])):
        if isinstance(v, str):
            v = scrub_text(
                v
            )  # URLs lose user-info and query values (votabench.runs.redact, as in the manifest)
            if k == "model":
                v = _published_model(v)
        ok = (
            k in PUBLIC_OPTIONS
            and (v is None or isinstance(v, bool | int | float | str))
            and scrub_secrets({"value": v}) == {"value": v}  # no token-like value (sk-..., hf_...)
            and not (isinstance(v, str) and (len(v) > 200 or _NOT_ONE_LINE.search(v)))
            and not (isinstance(v, str) and any(key in v for key in keys))
        )
        if ok:
            public[k] = v
        elif isinstance(k, str) and _OPTION_NAME.fullmatch(k):  # names only, and only name-like ones
            withheld.append(k)
    return public, withheld


def _published_model(model: str) -> str:
    """A local model path as its last component (``SmolLM2-135M-Instruct.Q4_1.gguf``, ``d2po-final``): a
    row names the model, not the submitter's folders, which mean nothing elsewhere and may say who they
    are. A hub id (``Qwen/Qwen2-VL-7B-Instruct``) or a URL stays as it is; a relative path counts as local
    where it exists."""
    if "://" in model:
        return model
    path = Path(model).expanduser()
    local = path.is_absolute() or model.startswith(("~", "./", "../")) or path.exists()
    return path.name or model if local else model


def run_privileged(run_dir: Path, manifest: RunManifest) -> bool:
    """Whether the run's policy was privileged (given the episode's expert plan and the true state): what
    its manifest records, or what the policy's class declares (``privileged = True``) where it can be
    loaded here; either saying so is enough. Refuses a run that neither can tell."""
    from votabench.policies.base import is_privileged
    from votabench.registry import policies

    recorded = manifest.policy_privileged
    try:
        derived: bool | None = is_privileged(policies.get(manifest.policy))
    except Exception:  # a module:Class that does not import here (any error of its own): not derivable
        derived = None
    if recorded is None and derived is None:
        raise SubmissionError(
            f"{run_dir}: cannot tell whether policy {manifest.policy!r} was privileged: manifest.json "
            "does not record it (a run of an older votabench) and the policy does not load here; rerun "
            "it with this votabench"
        )
    return bool(recorded) or bool(derived)


def read_run(run_dir: Path) -> tuple[RunManifest, list[EpisodeRecord]]:
    """The manifest and the (deduplicated, last-wins) episode records of a run directory, read strictly
    through :func:`votabench.runs.rundir.read_run`: a damaged complete line is an error naming ``file:line``
    (a torn last line is skipped there, so the run reads as partial)."""
    try:
        manifest, records, _ = rundir.read_run(Path(run_dir), strict=True, require_manifest=True)
    except rundir.RunDirError as e:
        raise SubmissionError(str(e)) from None
    assert manifest is not None  # require_manifest
    return manifest, records


@dataclass(frozen=True)
class _Split:
    result: SplitResult
    digest: str  # episodes_sha256 of the episodes the row covers, in split order
    partial: bool


def _split_result(
    split: str, manifest: RunManifest, records: list[EpisodeRecord], run_dir: Path, allow_partial: bool
) -> _Split:
    from votabench.data import load_episodes
    from votabench.scoring import metrics

    episodes = load_episodes(split)
    by_id = {e.id: e for e in episodes}
    # An episode that ended on an infrastructure error (network, a dead worker) has no result of the
    # model's: it is not recorded for the row (`eval --resume` runs it again), never a crashed episode.
    have = {r.episode_id: r for r in records if not r.retryable}
    infra = {r.episode_id for r in records if r.retryable}
    n_infra = len(infra)
    extra = sorted({r.episode_id for r in records} - set(by_id))
    if extra:
        raise SubmissionError(f"{run_dir}: {len(extra)} records are not {split} episodes (e.g. {extra[0]})")
    selected = [by_id[i] for i in manifest.episode_ids if i in by_id]
    if len(selected) != len(manifest.episode_ids):
        raise SubmissionError(f"{run_dir}: manifest.json selects episodes that are not in the {split} split")
    if selected and manifest.episodes_sha256 and episodes_digest(selected) != manifest.episodes_sha256:
        raise SubmissionError(
            f"{run_dir}: its episodes hash to {manifest.episodes_sha256[:16]}… in manifest.json, to "
            f"{episodes_digest(selected)[:16]}… here: the run used other data than this votabench's"
        )
    other_seed = [r for r in records if r.seed != manifest.seed]
    if other_seed:
        raise SubmissionError(
            f"{run_dir}: {len(other_seed)} of {len(records)} episodes were run with another seed than the "
            f"run's seed {manifest.seed} (e.g. {other_seed[0].episode_id} with seed {other_seed[0].seed}); "
            "a leaderboard row is one seed, every episode run with it"
        )
    written = _read_summary(run_dir)
    n_missing = sum(1 for e in selected if e.id not in have and e.id not in infra)
    if n_infra and not allow_partial and written.get("interrupted") is not True:
        raise SubmissionError(
            f"{run_dir}: {n_infra} episodes ended on infrastructure errors, not by the model (the run is "
            "not complete; `votabench eval` exited 3): run them again with `votabench eval --resume`, or "
            "pass --allow-partial to submit the other episodes marked partial"
        )
    if (written.get("interrupted") is True or n_missing) and not allow_partial:
        why = "interrupted" if written.get("interrupted") is True else f"{n_missing} selected not recorded"
        raise SubmissionError(
            f"{run_dir}: a partial run ({why}; {len(have)} of the {len(episodes)} {split} episodes "
            "recorded): finish it with `votabench eval --resume`, or pass "
            f"{opt('--allow-partial', 'allow_partial=True')} to submit it marked partial"
        )
    if len(have) < len(episodes) and not allow_partial:
        raise SubmissionError(
            f"{run_dir}: the run covers {len(have)} of the {len(episodes)} {split} episodes; a leaderboard "
            "row needs the whole split (run `votabench eval` without --limit/--types/--episodes), or pass "
            f"{opt('--allow-partial', 'allow_partial=True')} to submit it marked partial"
        )
    if not have:
        why = f" ({n_infra} ended on infrastructure errors)" if n_infra else ""
        raise SubmissionError(f"{run_dir}: the run has no recorded episodes{why}")
    covered = [e for e in episodes if e.id in have]
    ordered = [have[e.id] for e in covered]
    summary = metrics.summarize(ordered)
    complete = not n_infra and not n_missing and len(have) >= len(selected)
    _check_summary_file(
        run_dir, written, {**metrics.summarize(records), "n_infra_errors": n_infra, "complete": complete}
    )

    def score(d: dict[str, Any]) -> Score:
        # GC only where the run counted goal conditions for every episode (verify recomputes it).
        gc = {
            k: d[k]
            for k in ("gc", "plw_gc")
            if d.get(k) is not None and not summary["n_without_goal_conditions"]
        }
        return Score(n=d["n"], n_success=d["n_success"], sr=d["sr"] or 0.0, pl=d["pl"] or 0.0, **gc)

    steps = [
        EpisodeSteps(
            id=r.episode_id,
            seed=r.seed,
            steps=[s.step for s in r.steps],
            success=r.success,
            policy_errors=[s.index for s in r.steps if s.policy_error],
            end=r.end_reason if r.end_reason in ("error", "timeout", "parser_crash") else None,
        )
        for r in ordered
    ]
    result = SplitResult(
        by_type={label: score(d) for label, d in summary["by_type"].items()},
        overall=score(
            {
                "n": summary["n_episodes"],
                "n_success": summary["n_success"],
                "sr": summary["sr"],
                "pl": summary["pl"],
                "gc": summary["gc"],
                "plw_gc": summary["plw_gc"],
            }
        ),
        n_invalid_outputs=summary["n_invalid_outputs"],
        n_crashed=summary["n_crashed"],
        episodes=steps,
    )
    return _Split(result, episodes_digest(covered), len(covered) < len(episodes))


def _read_summary(run_dir: Path) -> dict[str, Any]:
    """What ``summary.json`` says ({} without one): only the fields it holds."""
    try:
        summary = rundir.read_summary(run_dir)
        return summary.model_dump(exclude_unset=True) if summary is not None else {}
    except rundir.RunDirError as e:
        raise SubmissionError(str(e)) from None


def _check_summary_file(run_dir: Path, written: dict[str, Any], summary: dict[str, Any]) -> None:
    # A summary.json that disagrees with the records means the run directory was edited or is stale.
    for key in ("n_episodes", "n_success", "n_infra_errors", "complete"):
        if key in written and written[key] != summary[key]:
            raise SubmissionError(
                f"{run_dir / 'summary.json'}: {key} = {written[key]}, but episodes.jsonl gives "
                f"{summary[key]}; the run directory is inconsistent (rerun `votabench eval --resume` to "
                "rewrite summary.json)"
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
    allow_partial: bool = False,
) -> Submission:
    """A ``reproduced`` submission from runs of the seen and/or unseen split with identical settings."""
    if not run_dirs:
        raise SubmissionError("give at least one run directory")
    runs = [(Path(d), *read_run(Path(d))) for d in run_dirs]
    first_dir, first, _ = runs[0]
    by_split: dict[LeaderboardSplit, _Split] = {}
    for run_dir, manifest, records in runs:
        split = manifest.split
        if not is_leaderboard_split(split):
            raise SubmissionError(f"{run_dir}: split {split!r}; the leaderboard has seen and unseen only")
        if split in by_split:
            raise SubmissionError(f"{run_dir}: a second run of the {split} split")
        if manifest.config.goal_wording != "human":
            raise SubmissionError(
                f"{run_dir}: goal_wording {manifest.config.goal_wording!r}; a leaderboard row reads the "
                "benchmark's human goals (templated goals are a diagnostic view)"
            )
        for key in _SHARED:
            a, b = getattr(first, key), getattr(manifest, key)
            if a != b:
                raise SubmissionError(
                    f"{run_dir}: {key} = {b!r}, but {first_dir} has {a!r}; one row, one setting"
                )
        try:
            by_split[split] = _split_result(split, manifest, records, run_dir, allow_partial)
        except ValidationError as e:
            raise _schema_error(e) from None

    privileged = [d for d, m, _ in runs if run_privileged(d, m)]
    if privileged and not baseline:
        raise SubmissionError(
            f"{privileged[0]}: policy {first.policy!r} is privileged (it was given the episode's expert "
            "plan and the simulator's true state), so its run is not a model's result; submit it as a "
            "reference point with --baseline"
        )
    data: dict[str, str | int] = {
        k: v
        for k, v in first.data.items()
        if k in ("format_version", "sources_digest", "upstream_commit")
        and isinstance(v, str | int)
        and not isinstance(v, bool)
    }
    for split, part in by_split.items():
        data[f"episodes_sha256.{split}"] = part.digest
    flags = rule_flags(first.rules)
    if flags is None:
        raise SubmissionError(f"{first_dir}: rules {first.rules!r} are not known to this votabench")
    args, withheld = public_policy_args(first.policy_args)
    settings: dict[str, Any] = {"observation": first.observation, "rules": first.rules, **args}
    sub_model = model or str(args.get("model") or first.policy)
    try:
        return Submission(
            name=name,
            label=label or (sub_model if method is None else f"{sub_model} + {method}"),
            model=sub_model,
            method=method or str(args.get("prompt_mode") or first.policy),
            base_model=base_model,
            settings=settings,
            source="reproduced",
            baseline=baseline,
            partial=any(p.partial for p in by_split.values()),
            provenance=Provenance(
                votabench_version=first.packages.get("votabench", __version__),
                git_commit=first.git_commit,
                data=data,
                backend=first.backend,
                rules=first.rules,
                observation=first.observation,
                rule_flags=flags,
                seed=first.seed,
                policy=first.policy,
                privileged=bool(privileged),
                policy_args=args,
                withheld_options=withheld,
                packages=dict(first.packages),
                created_at=first.created_at,
                cache_hits=sum(_cache_hits(records) for _, _, records in runs),
            ),
            splits={s: by_split[s].result for s in sorted(by_split, key=LEADERBOARD_SPLITS.index)},
            notes=notes,
        )
    except ValidationError as e:
        raise _schema_error(e) from None


def _cache_hits(records: Sequence[EpisodeRecord]) -> int:
    """The model calls of a run answered from the cache of model calls (:mod:`votabench.scoring.usage`)."""
    from votabench.scoring.usage import cache_counts

    return (cache_counts(records) or {}).get("hits", 0)


def _schema_error(e: ValidationError) -> SubmissionError:
    # Bad --name/--label/... or a run value the schema refuses: one line naming the fields, no traceback.
    parts = [line.strip().removeprefix("- ") for line in _format_errors(e, limit=3).splitlines()]
    return SubmissionError("the submission does not match the schema: " + "; ".join(parts))


def rule_flags(rules: str) -> dict[str, Any] | None:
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
        raise SubmissionError(f"{path} exists; pass {opt('--force', 'force=True')} to replace it")
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text)
        tmp.replace(path)
    except OSError as e:
        raise SubmissionError(f"{path}: cannot write ({e.strerror})") from None
    return size
