"""Helpers of the leaderboard tests (imported by name: pytest puts this folder on sys.path)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from votabench.data.models import LABEL_ORDER
from votabench.leaderboard.checks import SPLIT_TYPE_COUNTS

REPO = Path(__file__).resolve().parents[2]
LEADERBOARD = REPO / "leaderboard"
SUBMISSIONS = sorted((LEADERBOARD / "submissions").glob("*.json"))
PAPER = REPO.parent / "shared" / "paper" / "000_4b82ed0d1e81ad02.txt"


def reproduced_files() -> list[Path]:
    return [p for p in SUBMISSIONS if json.loads(p.read_text())["source"] == "reproduced"]


def reported_dict(split: str = "seen", sr: float = 10.0) -> dict[str, Any]:
    """A consistent reported row: every type at ``sr`` with PL = SR / 2 (sr must be k/n for every n)."""
    sizes = SPLIT_TYPE_COUNTS[split]
    return {
        "schema_version": 1,
        "name": "test-row",
        "label": "Test row",
        "model": "test-model",
        "method": "zero-shot",
        "source": "reported",
        "citation": {
            "title": "A paper",
            "authors": ["A. Author"],
            "year": 2025,
            "url": "https://example.org/paper",
            "where": "Table 1",
        },
        "splits": {
            split: {
                "by_type": {lab: {"n": sizes[lab], "sr": sr, "pl": sr / 2} for lab in LABEL_ORDER},
                "overall": {"n": sum(sizes.values()), "sr": sr, "pl": sr / 2},
            }
        },
    }


def committed(name: str, splits: tuple[str, ...] = ("seen",)) -> dict[str, Any]:
    """A committed row as a dict, cut down to ``splits`` (the seen split halves re-execution time)."""
    data = json.loads((LEADERBOARD / "submissions" / f"{name}.json").read_text())
    data["splits"] = {s: data["splits"][s] for s in splits}
    for s in [k for k in data.get("provenance", {}).get("data", {}) if k.startswith("episodes_sha256.")]:
        if s.split(".", 1)[1] not in splits:
            del data["provenance"]["data"][s]
    return data


def provenance(splits: tuple[str, ...] = ("seen",), **changes: Any) -> dict[str, Any]:
    """A complete provenance (the committed random row's) for a reproduced row of ``splits``."""
    prov = committed("votabench-random", ("seen", "unseen"))["provenance"]
    for split in ("seen", "unseen"):
        if split not in splits:
            del prov["data"][f"episodes_sha256.{split}"]
    return {**prov, **changes}
