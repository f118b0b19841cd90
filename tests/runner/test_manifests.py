"""One manifest type for eval, collect and train: written the same way, read through the one reader (older
layouts migrated), and one resume check that refuses in one line naming each changed setting."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from votabench_d2po.options import ConfigError, TrainRun
from votabench_d2po.rundir import TrainManifest, prepare, read_run_file, write_run_file
from votabench_treesearch.config import CollectConfig, SearchConfig
from votabench_treesearch.store import (
    CollectError,
    CollectManifest,
    CollectStore,
    CollectSummary,
    read_collect_summary,
)

from votabench.runner import RunConfig, RunError, Runner, select_episodes
from votabench.runs.records import RunManifest, RunSummary, check_resume, episodes_digest
from votabench.runs.rundir import RunDirError, read_manifest, read_manifest_file, read_summary

CFG = dict(policy="expert", split="seen", limit=3, lanes=2)


def _v2_eval_manifest(cfg: RunConfig) -> dict:
    """A manifest as votabench wrote it before version 3 (the run's identity at the top)."""
    eps = select_episodes(cfg)
    return {
        "schema_version": 2, "created_at": "2026-01-02T03:04:05+00:00", "policy": cfg.policy,
        "policy_args": {}, "backend": "symbolic", "rules": "reference", "observation": "text", "seed": 0,
        "split": cfg.split,
        "config": {"split": cfg.split, "types": None, "limit": cfg.limit, "episodes": None, "lanes": 2,
                   "workers": 0, "seed": 0, "observation": "text", "step_timeout": 300.0,
                   "episode_timeout": None, "max_infra_errors": 20, "executor": "local"},
        "episode_ids": [e.id for e in eps], "episodes_sha256": episodes_digest(eps),
        "data": {}, "packages": {"votabench": "0.1.0"}, "git_commit": None,
    }  # fmt: skip


def test_an_eval_run_records_its_whole_config(tmp_path: Path) -> None:
    out = tmp_path / "run"
    Runner(RunConfig(**CFG), out, progress=False).run()
    data = json.loads((out / "manifest.json").read_text())
    assert data["stage"] == "eval" and data["schema_version"] == 3
    assert data["config"]["policy"] == "expert" and data["config"]["limit"] == 3
    assert "policy" not in data  # one place for each setting
    m = read_manifest(out)
    assert isinstance(m, RunManifest) and not m.migrated
    assert (m.policy, m.split, m.seed, m.rules) == ("expert", "seen", 0, "reference")
    assert m.config == RunConfig(**CFG)


def test_an_older_eval_manifest_reads_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cfg = RunConfig(**CFG)
    Runner(cfg, out, progress=False).run()
    (out / "manifest.json").write_text(json.dumps(_v2_eval_manifest(cfg)))
    m = read_manifest(out)
    assert m is not None and m.migrated and m.created_at == "2026-01-02T03:04:05+00:00"
    assert (m.policy, m.config.limit, m.config.ray_workers) == ("expert", 3, 2)  # absent: the default
    with pytest.raises(RunError, match=r"cannot resume .*: seed \(was 0, now 1\) differs from the recorded"):
        Runner(RunConfig(**{**CFG, "seed": 1}), out, resume=True, progress=False).run()
    res = Runner(RunConfig(**{**CFG, "lanes": 1}), out, resume=True, progress=False).run()  # lanes: free
    assert res.n_skipped == 3 and res.n_new == 0
    rewritten = json.loads((out / "manifest.json").read_text())  # in this votabench's layout now
    assert rewritten["schema_version"] == 3 and rewritten["config"]["policy"] == "expert"


def test_the_resume_check_names_every_changed_setting_in_one_line(tmp_path: Path) -> None:
    out = tmp_path / "run"
    Runner(RunConfig(**CFG), out, progress=False).run()
    changed = {**CFG, "limit": 2, "episode_timeout": 9.0, "policy_args": {"noise": 1}}
    with pytest.raises(RunError) as e:
        Runner(RunConfig(**changed), out, resume=True, progress=False).run()
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"cannot resume {out}: ")
    for part in ("policy_args.noise (was None, now 1)", "episode_timeout (was None, now 9.0)",
                 "episode_ids (was ['", "now ['", "episodes_sha256 (was '"):  # fmt: skip
        assert part in msg, msg
    assert "limit (" not in msg  # the selection is compared through the ids it selects


def test_a_manifest_of_another_stage_or_a_newer_votabench_is_refused(tmp_path: Path) -> None:
    (tmp_path / "manifest.json").write_text(json.dumps({"stage": "collect", "schema_version": 3}))
    with pytest.raises(RunDirError, match=r"not a valid run manifest \(it is a collect manifest"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"stage": "eval", "schema_version": 99}))
    with pytest.raises(RunDirError, match="manifest schema 99 is newer"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(
        json.dumps({"stage": "eval", "config": {"policy": "x", "lanes": 0}})
    )
    with pytest.raises(RunDirError, match="lanes must be >= 1"):  # the spec's own check, in one line
        read_manifest(tmp_path)


def test_the_summary_is_typed_and_written_as_computed(tmp_path: Path) -> None:
    out = tmp_path / "run"
    res = Runner(RunConfig(**CFG), out, progress=False).run()
    text = (out / "summary.json").read_text()
    assert text == json.dumps(res.summary, indent=2) + "\n"  # the model changes nothing of what it holds
    summary = read_summary(out)
    assert isinstance(summary, RunSummary) and summary.n_episodes == 3 and summary.complete is True
    assert summary.by_type["Pick & Place"].n == res.summary["by_type"]["Pick & Place"]["n"]
    assert summary.to_json() == text
    (out / "summary.json").write_text(json.dumps({"n_episodes": "many"}))
    with pytest.raises(RunDirError, match=r"not a valid run summary \(n_episodes: "):
        read_summary(out)


# ------------------------------------------------------------------------------------------- collect
def _collect_manifest(**changes: Any) -> CollectManifest:
    return CollectManifest(config=CollectConfig.of(SearchConfig(**changes), split="train"))


def test_a_collection_resumes_under_the_same_check(tmp_path: Path) -> None:
    CollectStore(tmp_path, _collect_manifest()).close()
    (tmp_path / "sft.jsonl").write_text("")  # a collection is there
    with pytest.raises(CollectError) as e:
        CollectStore(tmp_path, _collect_manifest(tau=3.0, k=4), resume=True)
    assert str(e.value) == (
        f"cannot resume {tmp_path}: k (was 5, now 4), tau (was 3.75, now 3.0) differ from the recorded run; "
        "use the same options, or a new output folder"  # the API's words: no --out to pass here
    )
    free = CollectManifest(config=CollectConfig.of(SearchConfig(), split="train", workers=4, executor="ray"))
    CollectStore(tmp_path, free, resume=True).close()  # where it runs is no setting of the data


def test_an_older_collection_manifest_is_migrated(tmp_path: Path) -> None:
    legacy = {
        "schema": "votabench.collect/1", "split": "train", "policy": "noisy-expert", "policy_args": {},
        "judge": "oracle", "judge_args": {}, "backend": "symbolic", "backend_args": {},
        "config": {**SearchConfig().to_dict(), "observation": "image"}, "votabench_version": "0.1.0",
        "workers": 2, "episode_batch": 1, "executor": "local",
    }  # fmt: skip
    (tmp_path / "collect").mkdir()
    (tmp_path / "collect" / "manifest.json").write_text(json.dumps(legacy))
    m = read_manifest_file(tmp_path / "collect" / "manifest.json", CollectManifest)
    assert m is not None and m.migrated and m.created_at is None
    assert (m.config.observation, m.config.workers, m.packages) == ("image", 2, {"votabench": "0.1.0"})
    (tmp_path / "sft.jsonl").write_text("")
    with pytest.raises(CollectError, match=r"observation \(was 'image', now 'text'\) differs"):
        CollectStore(tmp_path, _collect_manifest(), resume=True)


def test_a_collection_s_summary_is_typed(tmp_path: Path) -> None:
    store = CollectStore(tmp_path, _collect_manifest())
    store.write_summary({"n_episodes": 2, "n_success": 1, "success_rate": 0.5, "status": {"success": 1}})
    store.close()
    summary = read_collect_summary(tmp_path)
    assert isinstance(summary, CollectSummary) and summary.success_rate == 0.5
    again = CollectStore(tmp_path, _collect_manifest(), resume=True)
    with pytest.raises(ValueError, match="n_success"):  # a summary the collector never writes
        again.write_summary({"n_success": "x"})
    again.close()


# --------------------------------------------------------------------------------------------- train
def _train_manifest(tmp_path: Path, **options: object) -> dict:
    run = TrainRun("d2po", str(tmp_path / "base"), str(tmp_path / "data"), {"learning_rate": 1e-3, **options})
    return TrainManifest(config=run).model_dump(mode="json")


def _checkpoint(out: Path) -> None:
    (out / "checkpoint-2").mkdir(parents=True)
    (out / "checkpoint-2" / "trainer_state.json").write_text('{"global_step": 2}')


def test_a_training_resumes_under_the_same_check(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _checkpoint(out)
    write_run_file(out, {**_train_manifest(tmp_path), "status": "interrupted", "global_step": 2})
    recorded = read_run_file(out)
    assert (
        recorded is not None
        and recorded.status == "interrupted"
        and recorded.model_extra == {"global_step": 2}
    )
    with pytest.raises(ConfigError, match=r"options\.learning_rate \(was 0\.001, now 0\.002\) differs"):
        prepare(out, _train_manifest(tmp_path, learning_rate=2e-3), True, False, write=False)
    changed_free = _train_manifest(tmp_path, logging_steps=5)  # FREE_OPTIONS may change
    assert prepare(out, changed_free, True, False, write=False) == out / "checkpoint-2"


def test_an_older_training_run_file_is_migrated(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _checkpoint(out)
    legacy = {"method": "d2po", "base_model": str(tmp_path / "base"), "data": str(tmp_path / "data"),
              "config": {"learning_rate": 1e-3}, "status": "interrupted", "global_step": 2}  # fmt: skip
    (out / "votabench_train.json").write_text(json.dumps(legacy))
    m = read_run_file(out)
    assert m is not None and m.migrated and m.status == "interrupted"
    assert m.config == TrainRun(
        "d2po", str(tmp_path / "base"), str(tmp_path / "data"), {"learning_rate": 1e-3}
    )
    dpo = _train_manifest(tmp_path)
    dpo["config"]["method"] = "dpo"
    with pytest.raises(ConfigError, match=r"cannot resume .*: method \(was 'd2po', now 'dpo'\) differs"):
        prepare(out, dpo, True, False, write=False)
    assert prepare(out, _train_manifest(tmp_path), True, False, write=False) == out / "checkpoint-2"


def test_check_resume_takes_each_stage_s_error_and_hint() -> None:
    old = RunManifest(config=RunConfig(policy="expert"))
    new = RunManifest(config=RunConfig(policy="random", lanes=3))
    with pytest.raises(KeyError, match=r"x: policy \(was 'expert', now 'random'\) differs .*; do this"):
        check_resume(old, new, "x", error=KeyError, hint="do this")
