"""Issue 21, item 9c: bidi overrides, zero-width and look-alike characters in labels went raw into
README.md and index.html ("GPT-4o" three times, each a different string). Reproduced first: a label with
a hidden character or a look-alike letter is refused naming the character; two rows of one kind whose
labels look the same are refused by ``build``; anything hidden that reaches the renderers is shown."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from lb_helpers import LEADERBOARD, reported_dict
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.leaderboard.build import md_text, scan_entries
from votabench.leaderboard.submission import SubmissionError, name_skeleton, parse_submission, visible


def _parse(**fields: str) -> None:
    parse_submission(json.dumps({**reported_dict(), **fields}).encode(), origin="row.json")


@pytest.mark.parametrize(
    ("label", "named"),
    [
        ("\u202eo4-TPG", "U+202E (RIGHT-TO-LEFT OVERRIDE)"),
        ("GPT-4o\u200b", "U+200B (ZERO WIDTH SPACE)"),
        ("GPT\u2060-4o", "U+2060 (WORD JOINER)"),
        ("GPT-4o\ufeff", "U+FEFF (ZERO WIDTH NO-BREAK SPACE)"),
        ("GPT-4o\u2067", "U+2067 (RIGHT-TO-LEFT ISOLATE)"),
        ("GPT-4o\u00a0", "U+00A0 (NO-BREAK SPACE)"),
        ("GPT-4o\u3164", "U+3164 (HANGUL FILLER)"),
        ("GPT-4o\ue000", "U+E000 (unnamed)"),
    ],
)
def test_hidden_characters_are_refused_by_name(label: str, named: str) -> None:
    with pytest.raises(SubmissionError) as e:
        _parse(label=label)
    assert f"label: must be visible text: {named} is invisible" in str(e.value), str(e.value)


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("label", "GPT-4\u043e", "'GPT-4\u043e' mixes Latin letters with U+043E (CYRILLIC SMALL LETTER O)"),
        ("model", "gpt-4\u03bf", "mixes Latin letters with U+03BF (GREEK SMALL LETTER OMICRON)"),
        (
            "method",
            "\u0399CL",
            "mixes Latin letters with U+0399 (GREEK CAPITAL LETTER IOTA), a look-alike of 'I'",
        ),
        ("label", "\uff27PT-4o", "U+FF27 (FULLWIDTH LATIN CAPITAL LETTER G) is a look-alike of 'G'"),
        ("label", "\U0001d406PT-4o", "U+1D406 (MATHEMATICAL BOLD CAPITAL G) is a look-alike of 'G'"),
    ],
)
def test_look_alike_letters_in_row_names_are_refused(field: str, value: str, words: str) -> None:
    with pytest.raises(SubmissionError) as e:
        _parse(**{field: value})
    assert words in str(e.value), str(e.value)


@pytest.mark.parametrize(
    "label",
    [
        "LLaVA-1.6 (7B) + D\u00b2PO",
        "\u03bb-DPO",
        "\u042f\u043d\u0434\u0435\u043a\u0441 GPT",  # a Cyrillic word beside a Latin one
        "\u901a\u4e49\u5343\u95ee Qwen",
        "Caf\u00e9 (ours)",
        "GPT\u20114o",  # a non-breaking hyphen: no look-alike of a letter (build compares labels)
    ],
)
def test_names_in_other_scripts_and_marks_still_pass(label: str) -> None:
    _parse(label=label, method=label)


def test_validate_says_so_in_one_fail_line(tmp_path: Path) -> None:
    path = tmp_path / "row.json"
    path.write_text(json.dumps({**reported_dict(), "label": "GPT-4o\u202e"}))
    res = CliRunner().invoke(app, ["leaderboard", "validate", str(path)])
    assert res.exit_code == 1, res.output
    assert "U+202E (RIGHT-TO-LEFT OVERRIDE)" in res.output and "\u202e" not in res.output


def _write(site: Path, name: str, label: str) -> None:
    (site / "submissions").mkdir(parents=True, exist_ok=True)
    row = {**reported_dict("seen", 100.0), "name": name, "label": label}
    (site / "submissions" / f"{name}.json").write_text(json.dumps(row))


def test_build_refuses_rows_of_one_kind_whose_labels_look_the_same(tmp_path: Path) -> None:
    site = tmp_path / "leaderboard"
    _write(site, "a", "GPT-4o")
    _write(site, "b", "GPT\u20114o")  # a non-breaking hyphen
    _write(site, "c", "gpt-4O")
    _write(site, "d", "GPT-40")  # a zero for the o
    res = CliRunner().invoke(app, ["leaderboard", "build", "--dir", str(site)])
    assert res.exit_code == 1, res.output
    for name in ("b", "c", "d"):
        assert f"{site / 'submissions' / name}.json: label " in res.output
    assert res.output.count("looks the same as 'GPT-4o' of") == 3, res.output
    assert "refusing to build: 3 of 4 files are invalid" in res.output
    assert not (site / "README.md").exists() and not (site / "index.html").exists()


def test_a_reproduced_row_may_share_a_reported_rows_label(tmp_path: Path) -> None:
    site = tmp_path / "leaderboard"
    _write(site, "paper-random", "Random skills")  # the committed votabench-random row's label
    random_row = (LEADERBOARD / "submissions" / "votabench-random.json").read_text()
    (site / "submissions" / "votabench-random.json").write_text(random_row)
    entries, errors = scan_entries(site / "submissions")
    assert not errors and len(entries) == 2


def test_skeletons_and_what_the_renderers_show() -> None:
    assert name_skeleton("GPT\u20114\u043e") == name_skeleton("gpt-4o") == name_skeleton("GPT-40")
    assert name_skeleton("Qwen2-VL (7B)") != name_skeleton("Qwen2-VL (72B)")
    # Hidden characters never reach a page as they are: they are written out (the schema refuses them
    # in files; anything else handed to the renderers still shows).
    assert visible("a\u202eb\u200bc") == "a<U+202E>b<U+200B>c"
    assert md_text("GPT\u202e-4o") == "GPT\\<U+202E\\>-4o"
