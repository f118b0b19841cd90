"""benchmarks/real_model_sft.py: its fixed subsets (the same ids before and after a fine-tuning)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "real_model_sft.py"


def _script():
    spec = importlib.util.spec_from_file_location("real_model_sft", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_subsets_are_distinct_trials_the_same_each_time_and_seeded():
    from votabench.data import load_episodes

    script = _script()
    for split in ("seen", "unseen"):
        ids = script.subset(split, 40, 0)
        by_id = {e.id: e for e in load_episodes(split)}
        assert len(ids) == 40 and len({by_id[i].trial_id for i in ids}) == 40  # one annotation a trial
        assert ids == script.subset(split, 40, 0)  # fixed: before and after see the same episodes
        assert ids != script.subset(split, 40, 1)
        order = list(by_id)
        assert ids == sorted(ids, key=order.index)  # in load order, as --episodes runs them
