"""`validate`: every committed submission passes; the checks catch what they claim to catch."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import PAPER, SUBMISSIONS, provenance, reported_dict
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.data import load_episodes
from votabench.data.models import LABEL_ORDER
from votabench.leaderboard.checks import SPLIT_TYPE_COUNTS, episode_findings, validate
from votabench.leaderboard.submission import Submission, load_submission, parse_submission


def _validate(data: dict[str, Any]) -> list[str]:
    return validate(parse_submission(json.dumps(data)), check_episodes=False).errors


@pytest.mark.parametrize("path", SUBMISSIONS, ids=lambda p: p.name)
def test_every_committed_submission_validates(path: Path) -> None:
    sub = load_submission(path)
    report = validate(sub, str(path))
    assert report.ok, report.errors
    assert path.stem == sub.name
    # Reproduced rows are consistent exactly; only published rows may acknowledge anything.
    if sub.source == "reproduced":
        assert not report.acknowledged


def test_validate_cli_over_the_committed_files() -> None:
    res = CliRunner().invoke(app, ["leaderboard", "validate", "--dir", str(SUBMISSIONS[0].parent.parent)])
    assert res.exit_code == 0, res.output
    assert f"{len(SUBMISSIONS)}/{len(SUBMISSIONS)} valid" in res.output


def test_split_counts_equal_the_data() -> None:
    for split, sizes in SPLIT_TYPE_COUNTS.items():
        eps = load_episodes(split)
        assert {lab: sum(e.type_label == lab for e in eps) for lab in LABEL_ORDER} == sizes


def _paper_table(text: str, label: str) -> dict[str, list[float]]:
    """Rows of one LaTeX results table: full row name -> its 14 numbers."""
    end = text.index(rf"\label{{{label}}}")
    body = text[text.rindex(r"\begin{tabular}", 0, end) : end]
    rows: dict[str, list[float]] = {}
    base = ""
    for line in body.splitlines():
        line = line.replace(r"\midrule", "").replace(r"\bottomrule", "").strip().rstrip("\\")
        cells = [c.strip() for c in line.split("&")]
        if len(cells) != 15 or not cells[0]:
            continue
        name = cells[0].replace("$^2$", "²")
        if not name.startswith("+"):
            base = name
        full = name if not name.startswith("+") else f"{base} {name}"
        rows[full] = [float(re.sub(r"\\textbf\{([^}]*)\}", r"\1", c)) for c in cells[1:]]
    return rows


@pytest.mark.skipif(not PAPER.is_file(), reason=f"the paper's LaTeX source is not at {PAPER}")
def test_reported_rows_equal_the_papers_tables() -> None:
    text = PAPER.read_text()
    subs = [load_submission(p) for p in SUBMISSIONS]
    reported = {s.label: s for s in subs if s.source == "reported"}
    for split, label in (("seen", "tab:res_seen"), ("unseen", "tab:res_unseen")):
        table = _paper_table(text, label)
        assert len(table) == {"seen": 21, "unseen": 15}[split]
        ours = {lab: s for lab, s in reported.items() if split in s.splits}
        assert sorted(ours) == sorted(table)
        for row, values in table.items():
            r = ours[row].splits[split]
            got = [v for lab in LABEL_ORDER for v in (r.by_type[lab].sr, r.by_type[lab].pl)]
            assert [*got, r.overall.sr, r.overall.pl] == values, row
            assert (
                ours[row].citation is not None
                and f"Table {1 if split == 'seen' else 2}" in ours[row].citation.where
            )


def test_tampered_reported_sr_is_caught() -> None:
    path = next(p for p in SUBMISSIONS if p.name == "paper-gpt-4o.json")
    data = json.loads(path.read_text())
    data["splits"]["seen"]["by_type"]["Heat & Place"]["sr"] = 9.41  # printed: 8.41 = 9/107
    errors = _validate(data)
    assert any(
        "seen Heat & Place: SR 9.41 is not a whole number of successes out of 107" in e for e in errors
    )
    assert any("seen Overall: SR 14.3900 !=" in e and "episode-weighted mean" in e for e in errors), errors


def test_acknowledgements_must_match_real_findings() -> None:
    data = reported_dict("seen", 100.0)
    assert _validate(data) == []
    data["published_inconsistencies"] = [{"key": "seen/Overall/pl-aggregate", "note": "n/a"}]
    assert _validate(data) == [
        "published_inconsistencies lists 'seen/Overall/pl-aggregate', but that check passes (stale note)"
    ]
    data["splits"]["seen"]["overall"]["pl"] = 40.0
    assert _validate(data) == []  # now the note is true
    # A count mismatch can never be acknowledged.
    data["splits"]["seen"]["by_type"]["Pick & Place"]["n"] = 83
    data["published_inconsistencies"].append({"key": "seen/Pick & Place/count", "note": "n/a"})
    errors = _validate(data)
    assert any("n = 83, but the seen split has 84 Pick & Place episodes" in e for e in errors)


def _reproduced(split: str = "seen") -> dict[str, Any]:
    """A reproduced row with exact counts (every episode failed) and one-step sequences."""
    eps = load_episodes(split)
    data = reported_dict(split, 0.0)
    data.pop("citation")
    data["source"] = "reproduced"
    data["provenance"] = provenance((split,), policy="scripted", policy_args={})
    r = data["splits"][split]
    for sc in [*r["by_type"].values(), r["overall"]]:
        sc["n_success"] = 0
    r["episodes"] = [{"id": e.id, "seed": 0, "steps": ["done"], "success": False} for e in eps]
    return data


def test_reproduced_rows_are_checked_exactly() -> None:
    data = _reproduced()
    assert validate(Submission.model_validate(data)).ok
    bad = copy.deepcopy(data)
    bad["splits"]["seen"]["by_type"]["Examine & Light"]["sr"] = 0.004  # within published rounding, not exact
    errors = _validate(bad)
    assert errors == [
        "seen Examine & Light: SR 0.0040 != 100·0/72 = 0.0000  [seen/Examine & Light/sr-count]",
        "seen Overall: SR 0.0000 != 0.0005, the episode-weighted mean of the types"
        "  [seen/Overall/sr-aggregate]",
    ]
    bad = copy.deepcopy(data)
    bad["splits"]["seen"]["overall"]["n_success"] = 1
    bad["splits"]["seen"]["overall"]["sr"] = 100 / 549
    errors = _validate(bad)
    assert any("n_success 1 != 0, the sum over the types" in e for e in errors)
    assert any("SR 0.1821 != 0.0000, the episode-weighted mean" in e for e in errors)
    bad = copy.deepcopy(data)
    bad["published_inconsistencies"] = [{"key": "seen/Overall/sr-aggregate", "note": "x"}]
    with pytest.raises(Exception, match="only reported rows may acknowledge"):
        Submission.model_validate(bad)


def test_episode_sequences_unknown_duplicate_missing_and_outcomes() -> None:
    data = _reproduced()
    eps = data["splits"]["seen"]["episodes"]
    first = eps[0]["id"]
    eps[1] = dict(eps[0])  # a duplicate, and so episode 1 is missing
    eps.append({"id": "trial_NOPE#9", "seed": 0, "steps": ["done"], "success": False})
    errors = validate(Submission.model_validate(data)).errors
    assert any(f"seen: 1 episode id(s) appear more than once: {first}" in e for e in errors)
    assert any("seen: 1 episode id(s) are not in the seen split: trial_NOPE#9" in e for e in errors)
    assert any("seen: 1 of 549 episodes have no sequence" in e for e in errors)

    data = _reproduced()
    data["splits"]["seen"]["episodes"][0]["success"] = True  # sequences claim a success the scores lack
    index = {e.id: e.type_label for e in load_episodes("seen")}
    found = episode_findings(Submission.model_validate(data), lambda split: index)
    label = index[data["splits"]["seen"]["episodes"][0]["id"]]
    assert [f.message for f in found] == [
        f"seen {label}: the episode sequences record 1 successes, the scores say n_success = 0"
    ]
