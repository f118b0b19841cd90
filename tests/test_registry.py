"""The registry rejects options a factory does not take, with the options it does take."""

from __future__ import annotations

import pytest

from votabench import registry
from votabench.registry import RegistryError


def test_create_rejects_a_mistyped_option_and_names_the_real_ones():
    expected = r"does not take option\(s\) nosie; it takes: seed, noise, temperature"
    with pytest.raises(RegistryError, match=expected):
        registry.policies.create("noisy-expert", nosie=0.2)
    policy = registry.policies.create("noisy-expert", noise=0.2, seed=3)
    assert policy.noise == 0.2 and policy.seed == 3


def test_the_collector_rejects_a_mistyped_judge_option_before_writing_anything(tmp_path):
    from votabench_treesearch.search import TreeSearchCollector

    from votabench.data import load_episodes

    coll = TreeSearchCollector("noisy-expert", "oracle", judge_args={"progres": 5.0}, workers=2)
    with pytest.raises(RegistryError, match="judge 'oracle' does not take"):
        coll.collect(load_episodes("train")[:2], tmp_path / "out")
    assert not (tmp_path / "out").exists()  # no output folder, no worker process started


def test_unknown_names_list_the_available_ones():
    with pytest.raises(RegistryError, match=r"available: .*expert"):
        registry.policies.get("no-such-policy")
