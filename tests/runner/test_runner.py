"""The runner over whole splits with the real symbolic backend and the built-in policies."""

from __future__ import annotations

import json

import pytest

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import load_episodes
from votabench.runner import RunConfig, Runner, read_records
from votabench.runs.records import EpisodeRecord, RunManifest, json_schemas
from votabench.world.expert import solve


def run_both_splits(policy, tmp_path, **kw):
    out = {}
    for split in ("seen", "unseen"):
        cfg = RunConfig(policy=policy, split=split, lanes=32, **kw)
        out[split] = Runner(cfg, tmp_path / f"{policy}-{split}", progress=False).run()
    return out


def test_expert_succeeds_on_every_episode_it_can_solve(tmp_path):
    res = run_both_splits("expert", tmp_path)
    for split, r in res.items():
        assert r.summary["complete"] and r.summary["n_episodes"] == len(load_episodes(split))
        assert r.summary["n_crashed"] == 0
        recs = [EpisodeRecord.model_validate(d) for d in read_records(r.out_dir / "episodes.jsonl")]
        failed = [x for x in recs if not x.success]
        # An episode the expert can solve within the 25-output budget must succeed.
        backend = SymbolicBackend()
        for rec in failed:
            ep = next(e for e in load_episodes(split, ids=[rec.episode_id]))
            backend.reset(ep, 0)
            plan = solve(backend.state, ep)
            assert plan is None or len(plan) > 25, (rec.episode_id, rec.goal_failures, rec.steps[-3:])
        assert len(failed) <= 0.01 * len(recs)
        solved = len(recs) - len(failed)
        assert r.summary["n_success"] == solved


@pytest.mark.parametrize("policy", ["random", "replay"])
def test_random_and_replay_run_all_1195_episodes_without_a_crash(policy, tmp_path):
    res = run_both_splits(policy, tmp_path)
    assert sum(r.summary["n_episodes"] for r in res.values()) == 1195
    for r in res.values():
        assert r.summary["complete"] and r.summary["n_crashed"] == 0
        lines = (r.out_dir / "episodes.jsonl").read_text().splitlines()
        assert len(lines) == len({json.loads(x)["episode_id"] for x in lines}) == r.n_selected
    if policy == "replay":  # the upstream plans were validated in AI2-THOR
        for r in res.values():
            assert r.summary["sr"] >= 95.0
    else:
        assert all(r.summary["sr"] < 20.0 for r in res.values())


def strip_timings(recs):
    out = {}
    for r in recs:
        d = r.model_dump()
        d.pop("timings")
        for s in d["steps"]:
            s.pop("policy_s")
        out[d["episode_id"]] = d
    return out


def test_results_do_not_depend_on_lanes_and_follow_the_seed():
    base = dict(policy="random", split="seen", limit=40, policy_args={"seed": 3})
    one = Runner(RunConfig(lanes=1, **base), None, progress=False)
    one.run()
    many = Runner(RunConfig(lanes=13, **base), None, progress=False)
    many.run()
    assert strip_timings(one.records) == strip_timings(many.records)
    other = Runner(RunConfig(lanes=13, **{**base, "policy_args": {"seed": 4}}), None, progress=False)
    other.run()
    assert strip_timings(other.records) != strip_timings(one.records)


def test_one_batched_act_call_per_runner_step():
    calls = []

    class Counting:
        name = "counting"

        def reset(self, episodes):
            pass

        def act(self, inputs):
            calls.append(len(inputs))
            return ["done" if inp.history else f"find {inp.observation.object_words[0]}" for inp in inputs]

    r = Runner(
        RunConfig(policy="counting", split="seen", limit=20, lanes=8), None, progress=False, policy=Counting()
    )
    r.run()
    assert len(r.records) == 20 and all(x.n_outputs == 2 for x in r.records)
    assert max(calls) == 8 and sum(calls) == 40 and len(calls) == 6  # 3 rounds of 2 steps


def test_manifest_provenance_and_no_secrets(tmp_path):
    args = {"steps": "find apple", "api_key": "sk-very-secret", "auth": {"token": "t"}}
    cfg = RunConfig(policy="userpolicies:FindFirstObject", split="unseen", limit=3, policy_args=args)
    Runner(cfg, tmp_path / "run", progress=False).run()
    text = (tmp_path / "run" / "manifest.json").read_text()
    assert "sk-very-secret" not in text and "api_key" not in text and "token" not in text
    m = RunManifest.model_validate_json(text)
    assert m.policy_args == {"steps": "find apple"} and len(m.episode_ids) == 3
    assert m.data["sources_digest"] and m.packages["votabench"] and len(m.episodes_sha256) == 64
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert {"n_episodes", "n_success", "sr", "pl", "by_type"} <= set(summary)


def test_an_existing_run_needs_resume_and_the_same_settings(tmp_path):
    from votabench.runner import RunError

    cfg = RunConfig(policy="replay", split="seen", limit=4)
    Runner(cfg, tmp_path / "r", progress=False).run()
    with pytest.raises(RunError, match="pass resume=True to continue it"):
        Runner(cfg, tmp_path / "r", progress=False).run()
    with pytest.raises(RunError, match="seed"):
        Runner(RunConfig(policy="replay", split="seen", limit=4, seed=1), tmp_path / "r", resume=True).run()
    again = Runner(cfg, tmp_path / "r", resume=True, progress=False).run()
    assert again.n_new == 0 and again.n_skipped == 4 and again.summary["n_episodes"] == 4


def test_record_schemas_export():
    schemas = json_schemas()
    assert set(schemas) == {"RunManifest", "EpisodeRecord", "StepRecord", "RunSummary"}
    assert "episode_id" in schemas["EpisodeRecord"]["properties"]


def test_read_records_repairs_a_torn_tail_and_names_a_corrupt_line(tmp_path):
    from votabench.runner import RunError

    p = tmp_path / "episodes.jsonl"
    p.write_text('{"episode_id": "a"}\n{"episode_id": "b"}\n{"episode_id": "c", "succ')
    assert [r["episode_id"] for r in read_records(p, repair=True)] == ["a", "b"]
    assert p.read_text() == '{"episode_id": "a"}\n{"episode_id": "b"}\n'
    p.write_text('{"episode_id": "a"}\nnot json\n{"episode_id": "b"}\n')
    with pytest.raises(RunError, match="line 2 is corrupt"):
        read_records(p)


def test_export_json_schemas(tmp_path):
    from votabench.runs.records import export_json_schemas

    paths = export_json_schemas(tmp_path)
    assert sorted(p.name for p in paths) == [
        "EpisodeRecord.schema.json",
        "RunManifest.schema.json",
        "RunSummary.schema.json",
        "StepRecord.schema.json",
    ]
    assert json.loads((tmp_path / "EpisodeRecord.schema.json").read_text())["title"] == "EpisodeRecord"
