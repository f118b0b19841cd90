"""Property: any internally consistent reproduced row validates, and any single changed number is caught."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from lb_helpers import provenance

from votabench.data.models import LABEL_ORDER
from votabench.leaderboard.checks import SPLIT_TYPE_COUNTS, validate
from votabench.leaderboard.submission import Submission

SIZES = SPLIT_TYPE_COUNTS["unseen"]


@st.composite
def consistent_rows(draw: st.DrawFn) -> dict[str, Any]:
    by_type = {}
    for lab in LABEL_ORDER:
        n = SIZES[lab]
        k = draw(st.integers(0, n))
        sr = 100.0 * k / n
        by_type[lab] = {"n": n, "n_success": k, "sr": sr, "pl": sr * draw(st.floats(0.0, 1.0))}
    total = sum(SIZES.values())
    k = sum(t["n_success"] for t in by_type.values())
    overall = {
        "n": total,
        "n_success": k,
        "sr": 100.0 * k / total,
        "pl": sum(t["n"] * t["pl"] for t in by_type.values()) / total,
    }
    return {
        "name": "prop",
        "label": "prop",
        "model": "m",
        "method": "x",
        "source": "reproduced",
        "provenance": provenance(("unseen",), policy="p"),
        "splits": {
            "unseen": {
                "by_type": by_type,
                "overall": overall,
                "episodes": [{"id": "x#0", "seed": 0, "steps": ["done"]}],
            }
        },
    }


@settings(max_examples=60, deadline=None)
@given(
    consistent_rows(),
    st.sampled_from([*LABEL_ORDER, "overall"]),
    st.sampled_from(["sr", "pl"]),
    st.floats(1e-6, 5.0),
)
def test_consistent_rows_pass_and_one_changed_number_fails(
    row: dict[str, Any], where: str, metric: str, delta: float
) -> None:
    assert validate(Submission.model_validate(row), check_episodes=False).ok
    split = row["splits"]["unseen"]
    cell = split["overall"] if where == "overall" else split["by_type"][where]
    cell[metric] = cell[metric] + delta if cell[metric] + delta <= 100.0 else cell[metric] - delta
    report = validate(Submission.model_validate(row), check_episodes=False)
    assert not report.ok
    # A type's PL has no count behind it: the overall aggregate is what it breaks.
    label = "Overall" if where == "overall" or metric == "pl" else where
    assert any(e.startswith(f"unseen {label}") for e in report.errors), report.errors
