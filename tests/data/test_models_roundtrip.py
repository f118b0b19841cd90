"""Episode.to_dict is the plain data asdict gives (the manifest's digest of a selection depends on it)."""

from __future__ import annotations

from dataclasses import asdict

from votabench.data import load_episodes
from votabench.data.models import Episode


def test_to_dict_is_asdict_and_round_trips():
    for split in ("seen", "unseen"):
        for e in load_episodes(split)[:60]:
            d = e.to_dict()
            assert d == asdict(e)
            assert Episode.from_dict(d) == e
            d["goal"]["object"] = "changed"  # the goal is a fresh dict: changing it leaves the episode be
            assert e.goal.object != "changed"
