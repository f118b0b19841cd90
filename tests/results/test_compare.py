"""``votabench compare`` and its statistics: exact zero for identical runs, expert vs random, refusals,
seeded intervals, and the bootstrap's coverage on synthetic paired data with a known difference."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from results_helpers import make_run
from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.scoring import compare as cmp

LIMIT = 30  # 30 discordant episodes give McNemar p = 2 / 2**30 < 1e-6


def votabench(*args, check=True):
    """The command: in this process where it must succeed (fast), as a subprocess where it must fail
    (to see exactly what a user sees: exit status, stderr, no traceback)."""
    if check:
        res = CliRunner().invoke(app, list(map(str, args)), catch_exceptions=False)
        assert res.exit_code == 0, res.output
        return res
    return subprocess.run(
        [sys.executable, "-m", "votabench", *map(str, args)],
        capture_output=True,
        text=True,
        env={**os.environ, "COLUMNS": "200"},
        check=False,
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("cmp")
    return {
        "expert": make_run(base / "expert", "expert", limit=LIMIT),
        "expert-again": make_run(base / "expert-again", "expert", limit=LIMIT),
        "random": make_run(base / "random", "random", limit=LIMIT),
        "replay": make_run(base / "replay", "replay", types=["Heat & Place", "Cool & Place"]),
        "expert-hc": make_run(base / "expert-hc", "expert", types=["Heat & Place", "Cool & Place"]),
        "unseen": make_run(base / "unseen", "expert", split="unseen", limit=5),
        "seed1": make_run(base / "seed1", "expert", limit=LIMIT, seed=1),
        **{
            f"rnd{s}": make_run(
                base / f"rnd{s}", "random", limit=LIMIT, policy_args={"seed": s, "p_done": 0.0}
            )
            for s in range(3)
        },
    }


def rows(result):
    return {r["label"]: r for r in result["rows"]}


def test_two_runs_of_the_same_policy_and_seed_differ_by_exactly_zero(runs):
    res = json.loads(votabench("compare", runs["expert"], runs["expert-again"], "--json").stdout)
    assert res["n_shared"] == LIMIT and res["method"] == "paired bootstrap over episodes"
    for row in res["rows"]:
        (d,) = row["differences"]
        assert d["sr"] == 0.0 and d["sr_interval"] == [0.0, 0.0], row["label"]
        assert d["pl"] == 0.0 and d["pl_interval"] == [0.0, 0.0], row["label"]
        assert d["discordant"] == [0, 0] and d["mcnemar_p"] == 1.0


def test_expert_vs_random_is_100_points_with_a_tiny_p(runs):
    out = votabench("compare", runs["random"], runs["expert"])
    assert "**expert − random**" in out.stdout
    assert f"| Overall | {LIMIT} | +100.00 | [+100.00, +100.00] |" in out.stdout
    res = json.loads(votabench("compare", runs["random"], runs["expert"], "--json").stdout)
    overall = rows(res)["Overall"]["differences"][0]
    assert overall["sr"] == 100.0 and overall["sr_interval"] == [100.0, 100.0]
    assert overall["discordant"] == [0, LIMIT] and overall["mcnemar_p"] < 1e-6
    assert overall["mcnemar_p"] == 2 / 2**LIMIT
    # the other order: the first run is the reference
    back = json.loads(votabench("compare", runs["expert"], runs["random"], "--json").stdout)
    assert rows(back)["Overall"]["differences"][0]["sr"] == -100.0


def test_replay_vs_expert_on_its_failing_types(runs):
    res = json.loads(votabench("compare", runs["expert-hc"], runs["replay"], "--json").stdout)
    assert set(rows(res)) == {"Heat & Place", "Cool & Place", "Overall"} and res["warnings"] == []
    d = rows(res)["Overall"]["differences"][0]
    only_expert, only_replay = d["discordant"]
    assert only_expert > 0 and only_replay == 0
    assert d["sr"] == pytest.approx(-100 * only_expert / res["n_shared"])
    lo, hi = d["sr_interval"]
    assert lo <= d["sr"] <= hi < 0
    assert d["mcnemar_p"] == pytest.approx(2 / 2**only_expert)


@pytest.mark.parametrize(
    ("other", "field"), [("unseen", "splits"), ("seed1", "layout seeds")], ids=["split", "seed"]
)
def test_runs_of_different_settings_are_refused_with_one_line(runs, other, field):
    res = votabench("compare", runs["expert"], runs[other], check=False)
    assert res.returncode == 2 and res.stdout == ""
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert res.stderr.startswith(f"error: the runs' {field} differ (") and "--force" in res.stderr
    assert "Traceback" not in res.stderr


def test_only_the_shared_episodes_are_compared_and_the_rest_is_named(runs):
    res = json.loads(votabench("compare", runs["expert"], runs["expert-hc"], "--json").stdout)
    n_hc = len(json.loads((runs["expert-hc"] / "manifest.json").read_text())["episode_ids"])
    assert 0 < res["n_shared"] < LIMIT and rows(res)["Overall"]["n"] == res["n_shared"]
    tail = "episodes are not in every run and are left out"
    assert res["warnings"] == [
        f"{runs['expert']}: {LIMIT - res['n_shared']} of its {LIMIT} {tail}",
        f"{runs['expert-hc']}: {n_hc - res['n_shared']} of its {n_hc} {tail}",
    ]


def test_force_compares_anyway_and_says_so(runs):
    res = votabench("compare", runs["expert"], runs["seed1"], "--force")
    assert "warning: compared with --force although the runs' layout seeds differ" in res.stdout


def test_the_bootstrap_is_seeded(runs):
    args = ("compare", runs["rnd0"], runs["rnd1"], "--json", "--resamples", "500")
    one, two = (json.loads(votabench(*args, "--seed", "3").stdout) for _ in range(2))
    assert one == two
    a, b = rng_pair(np.random.default_rng(0), 80, 0.2)
    assert cmp.paired_bootstrap_interval(a, b, 2000, seed=5) == cmp.paired_bootstrap_interval(
        a, b, 2000, seed=5
    )
    assert cmp.paired_bootstrap_interval(a, b, 2000, seed=5) != cmp.paired_bootstrap_interval(
        a, b, 2000, seed=6
    )


def rng_pair(rng, n, diff):
    """Paired 0/1 outcomes with P(only b) - P(only a) = diff: (a, b) in {10, 01, 11, 00}."""
    p = [0.1, 0.1 + diff, 0.4, 0.4 - diff]
    kind = rng.choice(4, size=n, p=p)
    a = np.isin(kind, (0, 2)).astype(float)
    b = np.isin(kind, (1, 2)).astype(float)
    return a, b


def test_paired_bootstrap_covers_a_known_difference_about_95_percent_of_the_time():
    rng = np.random.default_rng(2024)
    diff, hits, sims = 0.1, 0, 200
    for i in range(sims):
        a, b = rng_pair(rng, 150, diff)
        lo, hi = cmp.paired_bootstrap_interval(a, b, resamples=1000, seed=i)
        hits += lo <= diff <= hi
    # 200 simulations: the binomial sd of the coverage is about 1.5 points
    assert 0.90 <= hits / sims <= 0.99, hits


def test_groups_of_seeds_are_paired_and_trial_clustered(runs):
    # layout seeds all 0: the k-th run of A is paired with the k-th run of B
    res = json.loads(
        votabench(
            "compare",
            "--group", f"A={runs['rnd0']},{runs['rnd1']},{runs['rnd2']}",
            "--group", f"B={runs['expert']},{runs['expert-again']},{runs['expert']}",
            "--json", "--resamples", "2000",
        ).stdout
    )  # fmt: skip
    assert res["method"] == "trial-clustered bootstrap, seeds paired by order" and res["paired_by"] == "order"
    overall = rows(res)["Overall"]
    assert overall["n_trials"] == len({cmp.trial_of(e) for e in load_ids(runs["expert"])})
    a = overall["groups"]["A"]["sr"]
    assert len(a["per_seed"]) == 3 and a["mean"] == pytest.approx(sum(a["per_seed"]) / 3)
    assert a["std"] == pytest.approx(float(np.std(a["per_seed"], ddof=1)))
    assert a["t_interval"] == pytest.approx(list(cmp.t_interval(a["per_seed"])))
    assert overall["groups"]["B"]["sr"] == {
        "mean": 100.0, "std": 0.0, "per_seed": [100.0] * 3, "interval": [100.0, 100.0],
        "t_interval": [100.0, 100.0],
    }  # fmt: skip
    d = overall["differences"][0]
    assert d["a"] == "A" and d["b"] == "B" and d["mcnemar_p"] is None
    assert d["sr"] == pytest.approx(100.0 - a["mean"])
    assert d["sr_per_seed"] == pytest.approx([100.0 - v for v in a["per_seed"]])
    assert d["sr_t_interval"] == pytest.approx(list(cmp.t_interval(d["sr_per_seed"])))
    # the library function on the same runs gives the same interval (its own stream, so within noise)
    lib = cmp.clustered_paired_interval(
        {k: sr_of(runs["expert"]) for k in range(3)}, {k: sr_of(runs[f"rnd{k}"]) for k in range(3)}
    )
    assert lib["diff"] == pytest.approx(d["sr"]) and lib["lo"] == pytest.approx(d["sr_interval"][0], abs=3)
    md = votabench("compare", "--group", f"A={runs['rnd0']},{runs['rnd1']}", "--group",
                   f"B={runs['expert']},{runs['expert-again']}").stdout  # fmt: skip
    assert "mean ± std over seeds [95% interval, trials resampled, seeds held]" in md
    assert "95% t-interval (seeds)" in md and "paired by order: the k-th run of each group" in md


def test_groups_are_paired_by_layout_seed_where_their_runs_have_distinct_ones(runs):
    # B lists its runs the other way round; pairing by layout seed puts seed 0 with seed 0
    res = json.loads(
        votabench(
            "compare", "--group", f"A={runs['expert']},{runs['seed1']}",
            "--group", f"B={runs['seed1']},{runs['expert-again']}", "--json", "--resamples", "500",
        ).stdout
    )  # fmt: skip
    assert res["paired_by"] == "layout seed"
    assert [g["seeds"] for g in res["groups"]] == [[0, 1], [0, 1]]
    assert res["groups"][1]["runs"] == [str(runs["expert-again"]), str(runs["seed1"])]
    for row in res["rows"]:
        (d,) = row["differences"]
        assert (d["sr"], d["sr_interval"], d["sr_t_interval"]) == (0.0, [0.0, 0.0], [0.0, 0.0]), row["label"]
        assert (d["pl"], d["pl_interval"]) == (0.0, [0.0, 0.0]), row["label"]


def test_unpaired_seeds_are_refused_with_one_line(runs):
    res = votabench(
        "compare", "--group", f"A={runs['rnd0']},{runs['rnd1']},{runs['rnd2']}",
        "--group", f"B={runs['expert']},{runs['expert-again']}", check=False,
    )  # fmt: skip
    assert res.returncode == 2 and "seeds are paired across groups" in res.stderr, res.stderr
    assert "(A: 3, B: 2)" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def load_ids(run):
    from votabench.runs.rundir import read_episodes

    return [r.episode_id for r in read_episodes(run)[0]]


def sr_of(run):
    from votabench.runs.rundir import read_episodes

    return {r.episode_id: float(r.success) for r in read_episodes(run)[0]}


def test_one_run_per_group_is_the_paired_bootstrap_over_episodes():
    rng = np.random.default_rng(1)
    a, b = rng_pair(rng, 60, 0.1)
    boot = cmp.bootstrap_means([a, b], 3000, np.random.default_rng(9))
    assert cmp.percentile_interval(boot[:, 1] - boot[:, 0]) == cmp.paired_bootstrap_interval(
        a, b, 3000, seed=9
    )


def test_mcnemar_exact_and_wilson_match_known_values():
    assert cmp.mcnemar_exact(0, 0) == 1.0
    assert cmp.mcnemar_exact(5, 5) == 1.0
    assert cmp.mcnemar_exact(0, 9) == pytest.approx(2 / 512)
    assert cmp.mcnemar_exact(2, 10) == pytest.approx(2 * (1 + 12 + 66) / 4096)  # 0.03857
    assert cmp.mcnemar_exact(0, 2000) == 0.0  # below the smallest float: printed as <1e-300
    assert cmp.format_p(0.0) == "<1e-300"
    lo, hi = cmp.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(27.75, abs=0.01)
    lo, hi = cmp.wilson(10, 10)
    assert hi == 100.0 and lo == pytest.approx(72.25, abs=0.01)
    lo, hi = cmp.wilson(81, 263)  # a textbook example: 0.3080 with [0.2553, 0.3662]
    assert (lo, hi) == pytest.approx((25.53, 36.62), abs=0.01)
    assert cmp.wilson(0, 0) is None
    assert math.isclose(sum(cmp.wilson(30, 60)) / 2, 50.0)


def test_plot_draws_the_differences(runs, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "diff.png"
    res = votabench("compare", runs["random"], runs["expert"], runs["expert-again"], "--plot", png)
    assert png.stat().st_size > 5000 and png.read_bytes()[:4] == b"\x89PNG"
    assert "**expert − random**" in res.stdout and "**expert-again − random**" in res.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--group", "nameless"], "--group expects NAME=DIR,DIR"),
        (["ONLY_ONE"], "give at least two run directories"),
        (["MISSING", "ONLY_ONE"], "is not a directory"),
    ],
)
def test_bad_invocations_are_one_line(runs, args, message):
    args = [str(runs["expert"]) if a == "ONLY_ONE" else a for a in args]
    res = votabench("compare", *args, check=False)
    assert res.returncode == 2 and message in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
