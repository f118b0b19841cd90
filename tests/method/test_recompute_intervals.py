"""``benchmarks/method/recompute_intervals.py`` and the outcomes helpers of ``benchmarks/method/stats.py``:
a synthetic outcomes file whose dev picks and intervals are known, the round-one t-intervals from the
committed per-seed rows, and one-line errors."""

from __future__ import annotations

import gzip
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.scoring.compare import clustered_paired_interval

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "method" / "recompute_intervals.py"
SEEDS = (0, 1, 2)
LRS = (1e-5, 3e-5)
SPLITS = {"dev": (10, 2), "seen": (12, 3), "unseen": (8, 2)}  # split -> (trials, annotations each)


def load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    sys.modules[name] = mod  # the command's own ``import stats`` finds this one
    spec.loader.exec_module(mod)
    return mod


stats = load("stats", ROOT / "benchmarks" / "method" / "stats.py")
recompute = load("recompute_intervals", SCRIPT)


def episodes(split):
    n_trials, per = SPLITS[split]
    return [f"trial_{split[0]}{t:02d}#{k}" for t in range(n_trials) for k in range(per)]


# dev SR of each (method, lr), the same in every seed: D²PO is best at 3e-5, DPO at 1e-5, SFT-continued
# ties (so the smaller lr, 1e-5)
DEV_SR = {("d2po", 1e-5): 0.5, ("d2po", 3e-5): 0.9, ("dpo", 1e-5): 0.7, ("dpo", 3e-5): 0.4}
DEV_SR |= {("sft-cont", 1e-5): 0.6, ("sft-cont", 3e-5): 0.6, ("S", None): 0.3}


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """The outcomes file, and the same numbers as arrays (arm -> seed -> split -> (success, pl))."""
    rng = np.random.default_rng(24)
    truth, rows = {}, []
    for arm, dev_sr in DEV_SR.items():
        for seed in SEEDS:
            for split in SPLITS:
                ids = episodes(split)
                if split == "dev":
                    success = (np.arange(len(ids)) < round(dev_sr * len(ids))).astype(int)
                    pl = [None] * len(ids)
                else:
                    trial_p = rng.random(SPLITS[split][0])  # a trial's annotations go together
                    success = (rng.random(len(ids)) < np.repeat(trial_p, SPLITS[split][1])).astype(int)
                    pl = [round(float(x), 4) for x in success * rng.uniform(0.3, 1.0, len(ids))]
                truth.setdefault(arm, {}).setdefault(seed, {})[split] = (success, pl)
                rows += [
                    {
                        "method": arm[0],
                        "lr": arm[1],
                        "seed": seed,
                        "split": split,
                        "episode": e,
                        "success": int(s),
                        "pl": p,
                    }
                    for e, s, p in zip(ids, success, pl, strict=True)
                ]
    path = tmp_path_factory.mktemp("outcomes") / "outcomes.jsonl"
    stats.write_outcomes(path, rows)
    return path, truth


def direct(truth, a, b, splits, metric):
    """The library call on dicts built straight from the arrays (not through the file)."""
    k = 0 if metric == "sr" else 1

    def scores(arm):
        return {
            s: {
                f"{sp}/{e}": float(v)
                for sp in splits
                for e, v in zip(episodes(sp), truth[arm][s][sp][k], strict=True)
            }
            for s in SEEDS
        }

    keys = {f"{sp}/{e}": sp for sp in splits for e in episodes(sp)}
    return clustered_paired_interval(scores(a), scores(b), splits=keys)


def test_dev_picks_the_best_lr_and_ties_go_to_the_smaller(synthetic):
    path, _ = synthetic
    picks = stats.pick_lrs(stats.read_outcomes(path))
    assert picks == {"d2po": 3e-5, "dpo": 1e-5, "sft-cont": 1e-5, "S": None}


def test_every_comparison_of_the_docs_matches_the_library_on_the_raw_numbers(synthetic, capsys):
    path, truth = synthetic
    rows = recompute.main([str(path), "--json"])
    printed = json.loads(capsys.readouterr().out)
    assert printed["picks"] == {"d2po": 3e-5, "dpo": 1e-5, "sft-cont": 1e-5, "S": None}
    assert [(r["b"], r["split"], r["metric"]) for r in rows] == [
        (b, sp, m)
        for b in ("DPO (lr 1e-05)", "SFT-continued (lr 1e-05)")
        for sp in ("seen+unseen", "seen", "unseen")
        for m in ("sr", "pl")
    ]
    d2po = ("d2po", 3e-5)
    for r in rows:
        assert r["a"] == "D²PO (lr 3e-05)"
        other = ("dpo", 1e-5) if r["b"].startswith("DPO") else ("sft-cont", 1e-5)
        want = direct(truth, d2po, other, r["split"].split("+"), r["metric"])
        for key in ("diff", "lo", "hi", "t_lo", "t_hi", "n_trials", "n_episodes"):
            assert r[key] == pytest.approx(want[key], abs=1e-12), (r["split"], r["metric"], key)
        # the difference is the mean over seeds of each seed's SR (PL) difference, in points
        k = 0 if r["metric"] == "sr" else 1
        per_seed = []
        for s in SEEDS:
            va = np.concatenate([np.asarray(truth[d2po][s][sp][k], float) for sp in r["split"].split("+")])
            vb = np.concatenate([np.asarray(truth[other][s][sp][k], float) for sp in r["split"].split("+")])
            per_seed.append(100 * (va.mean() - vb.mean()))
        assert r["diff"] == pytest.approx(np.mean(per_seed)) and r["lo"] <= r["diff"] <= r["hi"]
    union = rows[0]
    assert (union["n_trials"], union["n_episodes"]) == (12 + 8, 12 * 3 + 8 * 2)


def test_the_command_prints_the_markdown_table_and_lr_overrides_the_pick(synthetic):
    path, _ = synthetic
    res = subprocess.run(
        [sys.executable, str(SCRIPT), str(path), "--lr", "d2po=1e-5", "--resamples", "2000"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert out.startswith(
        "Learning rates (dev-picked unless --lr): D²PO 1e-05, DPO 1e-05, SFT-continued 1e-05"
    )
    assert "| comparison | split | metric | trials | episodes | difference |" in out
    assert "| D²PO (lr 1e-05) − DPO (lr 1e-05) | seen ∪ unseen | SR | 20 | 52 |" in out
    assert "| D²PO (lr 1e-05) − SFT-continued (lr 1e-05) | unseen | PL | 8 | 16 |" in out
    assert len([line for line in out.splitlines() if line.startswith("| D²PO")]) == 12


def test_round_one_t_intervals_come_from_the_committed_per_seed_rows(capsys):
    rows = recompute.main(["--round-one", str(ROOT / "benchmarks/method/results/strong.json")])
    out = capsys.readouterr().out
    # the numbers: D²PO − DPO on seen [-6.0, +37.0]; D²PO − SFT-continued on seen [-2.5, -0.3]
    assert "| D²PO − DPO | seen | SR | – | 549 | +15.48 | – | [-6.01, +36.98] |" in out
    assert "| D²PO − SFT-continued | seen | SR | – | 549 | -1.40 | – | [-2.54, -0.26] |" in out
    assert all(r["lo"] is None and r["n_trials"] is None for r in rows)  # no per-episode data committed


def test_outcomes_of_a_real_run_round_trip(tmp_path):
    run = tmp_path / "expert-seen"
    res = CliRunner().invoke(
        app,
        ["eval", "--policy", "expert", "--split", "seen", "--limit", "4", "--out", str(run), "--no-progress"],
    )
    assert res.exit_code == 0, res.output
    rows = stats.outcome_rows(run, method="expert", lr=None, seed=0, split="seen")
    assert len(rows) == 4 and all(r["success"] == 1 and r["pl"] == 1.0 for r in rows)
    assert all("#" in r["episode"] for r in rows)
    stats.write_outcomes(tmp_path / "o.jsonl", rows)
    assert stats.read_outcomes(tmp_path / "o.jsonl") == rows
    assert json.loads((tmp_path / "o.jsonl").read_text().splitlines()[0]).keys() == set(stats.OUTCOME_KEYS)


GOOD = {"method": "dpo", "lr": 1e-5, "seed": 0, "split": "seen", "episode": "t#0", "success": 1, "pl": 0.5}


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        ([{**GOOD, "pl": 1.5}], ":1: pl must be a number in [0, 1] or null (got 1.5)"),
        ([{**GOOD, "success": 2}], ":1: success must be 0 or 1"),
        ([GOOD, {**GOOD, "pl": 0.1}], ":2: a second line for"),
        ([{k: v for k, v in GOOD.items() if k != "seed"}], ":1: missing seed"),
        ([{**GOOD, "lr": "fast"}], ":1: lr must be a positive number or null"),
        (["not json"], ":1: not valid JSON"),
        ([], "no outcomes"),
    ],
)
def test_bad_outcomes_are_one_line_naming_the_line(tmp_path, lines, message):
    path = tmp_path / "o.jsonl"
    path.write_text("".join((x if isinstance(x, str) else json.dumps(x)) + "\n" for x in lines))
    with pytest.raises(SystemExit) as info:
        recompute.main([str(path)])
    assert str(info.value).startswith(f"error: {path}") and message in str(info.value)
    assert "\n" not in str(info.value)


def test_requests_that_cannot_be_answered_are_refused(synthetic, tmp_path):
    path, _ = synthetic
    rows = stats.read_outcomes(path)
    with pytest.raises(SystemExit, match="method 'ppo' is not in the outcomes"):
        recompute.main([str(path), "--pairs", "d2po:ppo"])
    no_dev = tmp_path / "no-dev.jsonl"
    stats.write_outcomes(no_dev, [r for r in rows if not (r["method"] == "dpo" and r["split"] == "dev")])
    with pytest.raises(SystemExit, match=r"method 'dpo' has lrs \[1e-05, 3e-05\] and no dev outcomes"):
        recompute.main([str(no_dev)])
    unpaired = tmp_path / "unpaired.jsonl"
    stats.write_outcomes(unpaired, [r for r in rows if not (r["method"] == "dpo" and r["seed"] == 2)])
    with pytest.raises(
        SystemExit, match=r"D²PO \(lr 3e-05\) vs DPO \(lr 1e-05\) on seen\+unseen: seeds are paired"
    ):
        recompute.main([str(unpaired)])


def test_gzipped_outcomes_read_the_same_and_a_broken_one_is_one_line(synthetic, tmp_path):
    path, _ = synthetic
    gz = tmp_path / "o.jsonl.gz"
    gz.write_bytes(gzip.compress(path.read_bytes()))
    assert stats.read_outcomes(gz) == stats.read_outcomes(path)
    for name, data in (("cut.jsonl.gz", gz.read_bytes()[:40]), ("plain.jsonl.gz", path.read_bytes())):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(SystemExit) as info:
            recompute.main([str(tmp_path / name)])
        assert str(info.value).startswith(f"error: {tmp_path / name}: cannot read it")
