"""Messages read as English: counts agree with their noun, objects are natural words with a/an."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import get_episode
from votabench.wording import a_an, plural

REPO = Path(__file__).resolve().parents[1]


def test_plural_and_article() -> None:
    assert plural(1, "published inconsistency") == "1 published inconsistency"
    assert plural(2, "published inconsistency") == "2 published inconsistencies"
    assert [plural(n, "episode") for n in (0, 1, 2)] == ["0 episodes", "1 episode", "2 episodes"]
    assert plural(3, "box") == "3 boxes" and plural(2, "day") == "2 days"
    assert [a_an(w) for w in ("apple slice", "mug", "egg", "CD", "HD screen")] == [
        "an apple slice",
        "a mug",
        "an egg",
        "a CD",
        "an HD screen",
    ]


def test_goal_conditions_name_objects_in_natural_words() -> None:
    # Heat & Place of a potato slice into a sink basin: no "a PotatoSliced is in a SinkBasin".
    be = SymbolicBackend(observation="none")
    be.reset(get_episode("trial_T20190909_115736_122556#0"), 0)
    failed = be.goal_report().failures
    assert "a potato slice is in a sink" in failed
    assert "the same potato slice is heated and in a sink" in failed
    assert not [c for c in failed if "Sliced" in c or " a a" in c or "a apple" in c]


def test_skill_reasons_name_objects_in_natural_words() -> None:
    be = SymbolicBackend(observation="none")
    be.reset(get_episode("trial_T20190909_115736_122556#0"), 0)
    be.step("find a potato")
    r = be.step("open the potato")
    assert r.reason == "a potato cannot be opened"


def test_validate_counts_one_published_inconsistency() -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "votabench",
            "leaderboard",
            "validate",
            "leaderboard/submissions/paper-gemini-1.5-pro.json",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "(1 published inconsistency acknowledged)" in r.stdout
