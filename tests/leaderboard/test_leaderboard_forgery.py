"""Attacks of a hostile submitter (issue 16, items 1, 2 and 14), each reproduced, then refused.

* seed cherry-picking: per episode, the first of seeds 0/1/2 that succeeded;
* a forged ``leaderboard/README.md``: Markdown, links, images and HTML in submitted strings;
* forged provenance: tampered or removed hashes and rule flags, rows run under other rules.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import SUBMISSIONS, committed, reported_dict
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.data import load_episodes
from votabench.leaderboard.build import HEADER, Entry, build, load_entries, md_text, render_markdown
from votabench.leaderboard.submission import Submission, SubmissionError, parse_submission
from votabench.leaderboard.submit import build_submission, rule_flags
from votabench.leaderboard.verify import VerifyError, verify
from votabench.runner import RunConfig, Runner
from votabench.runs.records import EpisodeRecord
from votabench.scoring import metrics

SEEDS = (0, 1, 2)


# ------------------------------------------------------------------------------- 16.1 seed cherry-picking
@pytest.fixture(scope="module")
def seed_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """Full seen-split runs of the noisy expert (40% wrong samples) with seeds 0, 1 and 2 (~2 s each)."""
    pytest.importorskip("votabench_treesearch")
    root = tmp_path_factory.mktemp("seeds")
    for seed in SEEDS:
        cfg = RunConfig(policy="noisy-expert", policy_args={"seed": seed}, split="seen", seed=seed)
        Runner(cfg, root / f"seed{seed}", progress=False).run()
    return {seed: root / f"seed{seed}" for seed in SEEDS}


def _records(run: Path) -> dict[str, EpisodeRecord]:
    return {
        r.episode_id: r
        for r in (EpisodeRecord.model_validate_json(line) for line in (run / "episodes.jsonl").open())
    }


def _cherry_picked(seed_runs: dict[int, Path]) -> list[EpisodeRecord]:
    """Per episode, the record of the first seed that succeeded (seed 0's when none did)."""
    by_seed = {s: _records(run) for s, run in seed_runs.items()}
    out = []
    for e in load_episodes("seen"):
        recs = [by_seed[s][e.id] for s in SEEDS]
        out.append(next((r for r in recs if r.success), recs[0]))
    return out


def test_submit_refuses_cherry_picked_seeds(seed_runs: dict[int, Path], tmp_path: Path) -> None:
    picked = _cherry_picked(seed_runs)
    honest = metrics.summarize(_records(seed_runs[0]).values())["sr"]
    assert metrics.summarize(picked)["sr"] > honest + 20  # the attack pays: 38.62 -> 68.12 SR here
    forged = tmp_path / "forged"
    forged.mkdir()
    shutil.copy(seed_runs[0] / "manifest.json", forged / "manifest.json")  # "run with seed 0"
    (forged / "episodes.jsonl").write_text("".join(r.model_dump_json() + "\n" for r in picked))
    n_other = sum(r.seed != 0 for r in picked)
    with pytest.raises(SubmissionError) as e:
        build_submission([forged], name="cherry")
    msg = str(e.value)
    assert f"{n_other} of 549 episodes were run with another seed than the run's seed 0" in msg
    assert "\n" not in msg


def _forged_file(seed_runs: dict[int, Path], tmp_path: Path) -> Path:
    """The honest seed-0 submission with its sequences and scores replaced by the cherry-picked ones."""
    picked = _cherry_picked(seed_runs)
    # noisy-expert is privileged, so its row is a baseline; the seeds are checked all the same.
    honest = build_submission([seed_runs[0]], name="cherry", baseline=True)
    data = honest.model_dump(mode="json", exclude_none=True)
    summary = metrics.summarize(picked)
    seen = data["splits"]["seen"]

    def score(d: dict[str, Any]) -> dict[str, Any]:
        return {"n": d["n"], "n_success": d["n_success"], "sr": d["sr"] or 0.0, "pl": d["pl"] or 0.0}

    seen["by_type"] = {lab: score(d) for lab, d in summary["by_type"].items()}
    seen["overall"] = score({**summary, "n": summary["n_episodes"]})
    seen["n_invalid_outputs"], seen["n_crashed"] = summary["n_invalid_outputs"], summary["n_crashed"]
    seen["episodes"] = [
        {
            "id": r.episode_id,
            "seed": r.seed,
            "steps": [s.step for s in r.steps],
            "success": r.success,
            "policy_errors": [s.index for s in r.steps if s.policy_error],
        }
        for r in picked
    ]
    path = tmp_path / "cherry.json"
    path.write_text(json.dumps(data))
    return path


def test_validate_and_verify_refuse_cherry_picked_seeds(seed_runs: dict[int, Path], tmp_path: Path) -> None:
    path = _forged_file(seed_runs, tmp_path)
    res = CliRunner().invoke(app, ["leaderboard", "validate", str(path)])
    assert res.exit_code == 1, res.output
    assert "were run with another seed than provenance.seed 0 (e.g. trial_" in res.output
    res = CliRunner().invoke(app, ["leaderboard", "verify", str(path)])
    assert res.exit_code == 1 and "scores reproduced exactly" not in res.output, res.output
    assert f"FAIL {path}" in res.output


def test_verify_replays_every_episode_with_the_provenance_seed() -> None:
    # An episode recording another seed than its row's cannot be re-executed under that other seed.
    data = committed("votabench-expert")
    data["splits"]["seen"]["episodes"][0]["seed"] = 1
    with pytest.raises(ValueError, match=r"1 of 549 episodes were run with another seed than provenance"):
        Submission.model_validate(data)


# -------------------------------------------------------------------------------- 16.2 a forged README
HOSTILE_LABELS = (
    "Mine | 99.99 | 99.99 | 99.99 | 99.99 | 99.99 | 99.99 | 99.99 |",
    "![pwn](https://evil.example/x.png) [click](https://evil.example)",
    "<img src=x onerror=alert(1)><b>bold</b></td></tr>",
    "**bold** _it_ `code` ~~gone~~ \\| &amp; &#124; <!-- c -->",
    "<https://evil.example> www.evil.example a@evil.example [1]: https://x",
)
HOSTILE_TITLE = "T*</em> ## Injected | row | <script>alert(1)</script> [a](javascript:alert(1)) `x"
HOSTILE_POLICY = "random` | <b>x</b> [y](https://evil.example) **z"


def _hostile_entries(tmp_path: Path) -> list[Entry]:
    entries = load_entries(SUBMISSIONS[0].parent)
    for i, label in enumerate(HOSTILE_LABELS):
        row = reported_dict("seen", 100.0)
        row.update(name=f"zz-hostile-{i}", label=label)
        row["citation"].update(title=HOSTILE_TITLE, authors=["A | B", "<i>C</i>"], where="Table 1 | x")
        entries.append(Entry(parse_submission(json.dumps(row)), tmp_path / f"zz-hostile-{i}.json"))
    rep = committed("votabench-random", ("seen", "unseen"))
    rep.update(name="zz-hostile-rep", label="Policy")
    rep["provenance"]["policy"] = HOSTILE_POLICY
    entries.append(Entry(parse_submission(json.dumps(rep)), tmp_path / "zz-hostile-rep.json"))
    return entries


def _md_tables(md: str) -> list[list[list[tuple[str, set[str]]]]]:
    """Every table of ``md`` as rendered by a CommonMark parser: rows of (cell text, inline token types)."""
    from markdown_it import MarkdownIt

    tables: list[list[list[tuple[str, set[str]]]]] = []
    in_row = False
    for tok in MarkdownIt("commonmark").enable("table").parse(md):
        if tok.type == "table_open":
            tables.append([])
        elif tok.type in ("tr_open", "tr_close"):
            in_row = tok.type == "tr_open"
            if in_row:
                tables[-1].append([])
        elif tok.type == "inline" and in_row:
            kids = tok.children or []
            tables[-1][-1].append(("".join(c.content for c in kids), {c.type for c in kids}))
    return tables


def test_markdown_keeps_submitted_strings_as_text(tmp_path: Path) -> None:
    from markdown_it import MarkdownIt

    entries = _hostile_entries(tmp_path)
    md = render_markdown(entries)
    tables = _md_tables(md)
    assert len(tables) == 4  # per split, the SR/PL table, then the GC table of the reproduced rows
    for i, split in enumerate(("seen", "unseen")):
        sr_table, gc_table = tables[2 * i], tables[2 * i + 1]
        n_rows = sum(split in e.sub.splits for e in entries)
        assert len(sr_table) == 1 + n_rows  # the header and one row per submission: nothing injected
        assert {len(row) for row in sr_table} == {15}  # Method + 7 × (SR, PL): no cell split or added
        with_gc = [e for e in entries if split in e.sub.splits and e.sub.splits[split].overall.gc is not None]
        assert with_gc and len(gc_table) == 1 + len(with_gc)  # the header and the reproduced rows
        assert {len(row) for row in gc_table} == {15}  # Method + 7 × (GC, PLW-GC)
    cells = {row[0][0]: row[0][1] for row in tables[0][1:]}
    for label in HOSTILE_LABELS:
        text = next(t for t in cells if t.startswith(label))
        assert text.removesuffix(" ≈") == label + " [2]" and cells[text] == {"text"}, (text, cells[text])

    tokens = MarkdownIt("commonmark").enable("table").parse(md)
    flat = [c for t in tokens for c in (t.children or [t])]
    html = [t.content for t in flat if t.type in ("html_inline", "html_block", "image")]
    assert html == [HEADER + "\n"]  # the generated-file comment, and nothing from a submission
    links = {t.attrs.get("href") for t in flat if t.type == "link_open"}
    urls = {e.sub.citation.url for e in entries if e.sub.citation}
    assert links == {"index.html", "../docs/leaderboard.md", "../docs/metrics.md", *urls}
    headings = [tokens[i + 1].content for i, t in enumerate(tokens) if t.type == "heading_open"]
    assert not [h for h in headings if "Injected" in h]
    items = [t.content for t in tokens if t.type == "inline"]
    assert any(f"policy {HOSTILE_POLICY}, backend symbolic" in c for c in _texts(tokens)), items
    assert any(HOSTILE_TITLE in c for c in _texts(tokens))


def _texts(tokens: list[Any]) -> list[str]:
    return ["".join(c.content for c in t.children or () if c.type in ("text", "code_inline")) for t in tokens]


def test_md_text_escapes_and_flattens() -> None:
    assert md_text("a|b") == "a\\|b"
    assert md_text("line\nnext\r\u2028x\tend") == "line next x end"
    assert md_text("<b>") == "\\<b\\>"
    assert md_text("Qwen2-VL (7B) + D²PO") == "Qwen2-VL (7B) + D²PO"  # ordinary labels stay readable


@pytest.mark.parametrize(
    ("where", "value"),
    [
        ("label", "Mine | 99.99 |\n| Injected row | 100.00"),
        ("citation.title", "A paper\n## Injected heading"),
        ("citation.where", "Table 1\r\n"),
        ("method", "zero\u2028shot"),
        ("model", "m\x00"),
    ],
)
def test_display_strings_must_be_one_line(where: str, value: str) -> None:
    row = reported_dict("seen", 100.0)
    obj = row
    *path, key = where.split(".")
    for part in path:
        obj = obj[part]
    obj[key] = value
    with pytest.raises(SubmissionError, match=rf"{where}: .*one line of printable text"):
        parse_submission(json.dumps(row))


def test_provenance_strings_must_be_one_line() -> None:
    data = committed("votabench-random")
    data["provenance"]["policy"] = "random\n| x | y |"
    with pytest.raises(SubmissionError, match=r"provenance.policy: .*one line of printable text"):
        parse_submission(json.dumps(data))


# ------------------------------------------------------------------------------------ 16.14 provenance
def test_tampered_episodes_hash_fails_verification() -> None:
    data = committed("votabench-random")
    data["provenance"]["data"]["episodes_sha256.seen"] = "0" * 64
    diffs = verify(Submission.model_validate(data)).differences
    assert any(
        d.startswith("seen: provenance.data episodes_sha256.seen is 000000")
        and "the seen episodes here hash" in d
        for d in diffs
    ), diffs


@pytest.mark.parametrize(
    ("remove", "message"),
    [
        ("data.sources_digest", "provenance.data: lacks sources_digest"),
        ("data.upstream_commit", "provenance.data: lacks upstream_commit"),
        ("data.episodes_sha256.seen", "provenance.data lacks episodes_sha256.seen"),
        ("rule_flags", "provenance.rule_flags: Field required"),
    ],
)
def test_fields_verify_depends_on_are_required(remove: str, message: str) -> None:
    data = committed("votabench-random")
    prov = data["provenance"]
    if remove.startswith("data."):
        del prov["data"][remove.removeprefix("data.")]
    else:
        del prov[remove]
    with pytest.raises(SubmissionError, match=message):
        parse_submission(json.dumps(data))


def test_unknown_or_malformed_provenance_data_is_refused() -> None:
    data = committed("votabench-random")
    data["provenance"]["data"]["model_sha256"] = "f" * 64  # a "hash" nothing checks: refused
    with pytest.raises(SubmissionError, match=r"provenance.data: unknown key 'model_sha256'"):
        parse_submission(json.dumps(data))
    data = committed("votabench-random")
    data["provenance"]["data"]["sources_digest"] = "not-a-digest"
    with pytest.raises(SubmissionError, match=r"sources_digest 'not-a-digest' is not a sha256"):
        parse_submission(json.dumps(data))


def test_other_upstream_commit_cannot_be_verified() -> None:
    data = committed("votabench-random")
    data["provenance"]["data"]["upstream_commit"] = "1" * 40
    with pytest.raises(VerifyError, match="was produced from upstream commit 1111111111"):
        verify(Submission.model_validate(data))


def test_rows_under_other_rules_are_marked(tmp_path: Path) -> None:
    site = tmp_path / "leaderboard"
    (site / "submissions").mkdir(parents=True)
    for name in ("votabench-random", "paper-gpt-4o"):
        shutil.copy(SUBMISSIONS[0].parent / f"{name}.json", site / "submissions")
    data = committed("votabench-random", ("seen", "unseen"))
    data.update(name="strict-random", label="Random under strict rules")
    data["provenance"].update(rules="strict", rule_flags=rule_flags("strict"))
    (site / "submissions" / "strict-random.json").write_text(json.dumps(data))
    build(site)
    md = (site / "README.md").read_text()
    # (a trailing " ≈" marks an SR interval overlapping the row above's)
    assert re.search(r"\| Random under strict rules † ‡ \(baseline\)( ≈)? \|", md)
    assert re.search(r"\| Random skills † \(baseline\)( ≈)? \|", md)  # reference rules: no mark
    assert "‡ = run under rules other than the reference evaluator's" in md
    page = (site / "index.html").read_text()
    assert page.count('<span class="badge rules" title="rules: strict') == 2  # one row per split
    assert page.count('class="badge rules"') == 2
