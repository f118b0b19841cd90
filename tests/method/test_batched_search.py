"""Batched on-policy tree search: episodes searched in lockstep, one sampling call per round."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from votabench_treesearch.builtin import NoisyExpertPolicy
from votabench_treesearch.search import TreeSearchCollector

from votabench.data import load_episodes


class CountingExpert(NoisyExpertPolicy):
    """The noisy expert with a batched sampler that counts its calls (its draws depend on the node only)."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.calls: list[int] = []

    def sample_batch(self, inputs, k, temperature):
        self.calls.append(len(inputs))
        return [self.sample(inp, k, temperature) for inp in inputs]


def _rows(out: Path) -> dict[str, list[dict]]:
    return {
        name: sorted(
            (json.loads(line) for line in (out / name).read_text().splitlines()),
            key=lambda r: (r["episode_id"], r["step"], json.dumps(r, sort_keys=True)),
        )
        for name in ("sft.jsonl", "action_pairs.jsonl", "state_pairs.jsonl")
    }


def test_batched_search_gives_the_same_data_in_fewer_calls(tmp_path: Path, monkeypatch) -> None:
    episodes = load_episodes("train")[:24]
    seq = TreeSearchCollector("noisy-expert", "oracle", config={"max_frontier": 3})
    s1 = seq.collect(episodes, tmp_path / "seq")
    policy = CountingExpert()
    monkeypatch.setattr("votabench.registry.policies.create", lambda name, **kw: policy)
    batched = TreeSearchCollector("noisy-expert", "oracle", config={"max_frontier": 3}, episode_batch=8)
    s2 = batched.collect(episodes, tmp_path / "bat")
    assert s1["n_success"] == s2["n_success"] > 0 and s1["n_sft"] == s2["n_sft"]
    assert _rows(tmp_path / "seq") == _rows(tmp_path / "bat")
    # One call per round, each with the nodes of up to 8 episodes.
    assert max(policy.calls) > 8 and len(policy.calls) < s2["nodes"] / 4
    assert sum(policy.calls) >= s2["nodes"]
    manifest = json.loads((tmp_path / "bat" / "collect" / "manifest.json").read_text())
    assert manifest["config"]["episode_batch"] == 8


def test_batched_search_times_add_up_to_the_run_not_batch_times_it(tmp_path: Path) -> None:
    """Issue 23.4: under episode_batch each episode's time is its own (its search code, its share of the
    batched sampling), so the episodes' times add up to at most the run's wall time and "other" is what
    the search code spent outside env, policy and judge, not the time spent waiting for other episodes."""
    episodes = load_episodes("train")[:16]
    col = TreeSearchCollector("noisy-expert", "oracle", config={"max_frontier": 3}, episode_batch=8)
    s = col.collect(episodes, tmp_path / "bat")
    ts = s["time_s"]
    assert s["n_episodes"] == 16 and s["nodes"] > 16
    assert 0 < ts["search"] <= s["wall_s"]
    assert ts["env"] + ts["policy"] + ts["judge"] <= ts["search"] + 1e-9
    records = [
        json.loads(x) for x in (tmp_path / "bat" / "collect" / "episodes.jsonl").read_text().splitlines()
    ]
    assert sum(r["stats"]["total_s"] for r in records) == pytest.approx(ts["search"])


def test_batched_search_resumes_and_records_a_failing_episode(tmp_path: Path, monkeypatch) -> None:
    episodes = load_episodes("train")[:6]
    policy = CountingExpert()

    def sample_batch(inputs, k, temperature):
        if any(inp.episode.id == episodes[2].id for inp in inputs):
            raise RuntimeError("boom")
        return [policy.sample(inp, k, temperature) for inp in inputs]

    policy.sample_batch = sample_batch  # type: ignore[method-assign]
    monkeypatch.setattr("votabench.registry.policies.create", lambda name, **kw: policy)
    col = TreeSearchCollector("noisy-expert", "oracle", episode_batch=1 + 1)
    s = col.collect(episodes[:4], tmp_path / "o")
    assert s["n_episodes"] == 4 and s["status"].get("error", 0) >= 1
    assert any("boom" in e["error"] for e in s["errors"])
    s = col.collect(episodes, tmp_path / "o", resume=True)  # the recorded four are not searched again
    assert s["n_episodes"] == 6


def test_episode_batch_with_workers_is_refused() -> None:
    with pytest.raises(ValueError, match="use it with workers=0"):
        TreeSearchCollector("noisy-expert", "oracle", workers=2, episode_batch=4)


def test_hf_policy_samples_many_nodes_in_one_generate(tmp_path: Path) -> None:
    pytest.importorskip("transformers", reason="the [hf] extra is not installed")
    from votabench_hf.policy import HFPolicy
    from votabench_hf.tiny import build_tiny_text_model

    from votabench.backends.symbolic import SymbolicBackend
    from votabench.policies.base import AgentInput

    policy = HFPolicy(model=str(build_tiny_text_model(tmp_path / "m")), prompt_mode="sft", max_tokens=6)
    calls = []
    generate = policy.lm.generate
    policy.lm.generate = lambda prompts, *a, **kw: calls.append(len(prompts)) or generate(prompts, *a, **kw)
    backend = SymbolicBackend(observation="text")
    inputs = [AgentInput(0, ep, backend.reset(ep, 0), []) for ep in load_episodes("train")[:3]]
    outs = policy.sample_batch(inputs, 4, 0.8)
    assert calls == [3] and [len(o) for o in outs] == [4, 4, 4]
    assert outs[0][0].meta["prompt_template"] == "sft-text" and outs[0][0].meta["sample_index"] == 0
    assert len(policy.sample(inputs[0], 2, 0.8)) == 2
