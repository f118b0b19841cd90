"""A record with values JSON cannot hold (numpy scalars, lone surrogates, deep nesting) never stops a run."""

from __future__ import annotations

import json

import pytest
from test_eval_cli import lines, votabench

from votabench.loop.session import EpisodeSession
from votabench.runner import RunConfig, Runner, read_records
from votabench.runs.records import MAX_DEPTH, MAX_STR, EpisodeRecord, StepRecord, json_safe


@pytest.mark.parametrize("workers", ["0", "2"])
def test_odd_policy_meta_is_recorded_and_the_run_completes(tmp_path, workers):
    out = tmp_path / "run"
    args = ["eval", "--policy", "userpolicies:OddMeta", "--split", "seen", "--limit", "6", "--lanes", "2"]
    p = votabench(*args, "--workers", workers, "--out", str(out), "--no-progress")
    assert p.returncode == 0, p.stderr
    recs = lines(out)
    assert len(recs) == 6 and not any(r["error"] for r in recs)
    assert json.loads((out / "summary.json").read_text())["complete"]
    step = recs[0]["steps"][0]
    meta = step["policy_meta"]
    assert meta["logprob"] == -1.5 and meta["token_ids"] == [0, 1, 2]
    assert meta["id"] == "cmpl-\ufffd" and step["raw"].startswith("Reasoning: \ufffd\ufffd Action:")
    depth, node = 0, meta["usage"]
    while isinstance(node, dict):
        node, depth = node["next"], depth + 1
    assert depth == MAX_DEPTH - 1 and node.startswith("<truncated: nested deeper than")
    # The records read back as the models they are (what report and submit do), with the replay's results.
    replay = votabench("eval", "--policy", "replay", "--split", "seen", "--limit", "6", "--out",
                       str(tmp_path / "replay"), "--no-progress")  # fmt: skip
    assert replay.returncode == 0, replay.stderr
    success = {r["episode_id"]: r["success"] for r in lines(tmp_path / "replay")}
    assert {r.episode_id: r.success for r in map(EpisodeRecord.model_validate, recs)} == success


def test_a_record_that_still_cannot_be_written_is_a_stub_and_resume_does_not_retry_it(tmp_path, monkeypatch):
    from votabench.data import load_episodes

    target = load_episodes("seen")[2].id
    real = EpisodeSession.record

    def record(self, timings=None):  # a value attached after construction, which no validator saw
        rec = real(self, timings)
        if self.episode.id == target:
            rec.steps[0].policy_meta["handle"] = object()
        return rec

    monkeypatch.setattr(EpisodeSession, "record", record)
    cfg = RunConfig(policy="replay", split="seen", limit=5, lanes=2)
    res = Runner(cfg, tmp_path / "run", progress=False).run()
    assert res.summary["complete"] and res.summary["n_episodes"] == 5
    recs = {r["episode_id"]: r for r in read_records(tmp_path / "run" / "episodes.jsonl")}
    assert len(recs) == 5
    stub = recs[target]
    assert stub["error_kind"] == "record" and "could not be written" in stub["error"] and not stub["success"]
    assert stub["n_outputs"] > 0  # the episode's counts survive
    again = Runner(cfg, tmp_path / "run", resume=True, progress=False).run()
    assert again.n_skipped == 5 and again.n_new == 0


def test_json_safe_limits():
    assert json_safe(float("nan")) is None and json_safe({1: (2, {3})}) == {"1": [2, [3]]}
    long = json_safe("x" * (MAX_STR + 10))
    assert len(long) < MAX_STR + 50 and long.endswith("[truncated 10 characters]")
    loop: dict = {}
    loop["self"] = loop
    assert json_safe(loop) == {"self": "<cycle>"}
    assert json_safe(10**5000).startswith("<int of")
    assert json_safe(object()).startswith("<object object")
    # A non-text raw response is kept as text rather than failing validation.
    s = StepRecord(index=0, step="x", raw={"a": 1}, kind="invalid", success=False, counted=True)
    assert s.raw == '{"a": 1}'
    # A lone surrogate escaped in JSON ("\\ud800") reads back as U+FFFD, so the record can be written again.
    rec = EpisodeRecord.model_validate(
        json.loads(
            '{"episode_id":"e","split":"seen","task_type":"t","type_label":"l","success":false,'
            '"end_reason":"error","error":"bad \\ud800"}'
        )
    )
    assert rec.error == "bad \ufffd"


@pytest.mark.parametrize(
    "value",
    [
        {"usage": {"prompt_tokens": 3}, "http_attempts": [{"status": 200, "s": 0.1}], "id": "x"},
        {"a": [1, [2, [3, None]]], "b": True, "c": -1.5, "d": "é"},
        {"deep": {"n": {"n": {"n": "x"}}}},
    ],
)
def test_plain_metadata_is_kept_as_the_very_object(value) -> None:
    from votabench.runs.records import _plain_value

    assert _plain_value(value) and json_safe(value) == value
    s = StepRecord(index=0, step="x", kind="invalid", success=False, counted=True, policy_meta=value)
    assert s.policy_meta == value


@pytest.mark.parametrize(
    "value",
    [
        {"n": float("inf")},
        {"s": "\ud800"},
        {1: "int key"},
        {"t": (1, 2)},
        {"x": "y" * (MAX_STR + 1)},
        {"many": ["z" * 90_000] * 30},  # each string fits, all of them exceed the value's budget
        {"n": 2**70},
    ],
)
def test_metadata_json_cannot_hold_as_it_is_goes_through_json_safe(value) -> None:
    from votabench.runs.records import _plain_value

    assert not _plain_value(value)
    s = StepRecord(index=0, step="x", kind="invalid", success=False, counted=True, policy_meta=value)
    assert s.policy_meta == json_safe(value)
    json.dumps(s.model_dump(), allow_nan=False)


def test_metadata_nested_past_the_depth_limit_is_cut() -> None:
    from votabench.runs.records import _plain_value

    node: dict = {}
    top = node
    for _ in range(MAX_DEPTH + 3):
        node["n"] = {}
        node = node["n"]
    assert not _plain_value(top)
    assert "<truncated: nested deeper" in json.dumps(json_safe(top))
