"""The trial-clustered, seed-paired bootstrap and the seeds' t-interval (``votabench.scoring.compare``):
a hand-computed case whose whole bootstrap distribution is enumerated, and the properties that make
the interval honest (identical runs, clustering, paired seeds)."""

from __future__ import annotations

import itertools
import json
import math
import time
from collections import Counter
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from votabench.scoring import compare as cmp

ROOT = Path(__file__).resolve().parents[2]

# The hand case: 2 trials x 2 episodes (annotations #0, #1), 2 seeds.
#   seed 0: A 1 1 | 0 1   B 0 0 | 0 1   -> A 3/4, B 1/4: +50 points
#   seed 1: A 1 0 | 0 0   B 0 0 | 0 1   -> A 1/4, B 1/4:   0 points
# Mean over seeds of A - B per trial: t1 (2 + 1) / 2 over 2 episodes = 0.75; t2 (0 - 1) / 2 / 2 = -0.25.
HAND_A = {0: {"t1#0": 1, "t1#1": 1, "t2#0": 0, "t2#1": 1}, 1: {"t1#0": 1, "t1#1": 0, "t2#0": 0, "t2#1": 0}}
HAND_B = {0: {"t1#0": 0, "t1#1": 0, "t2#0": 0, "t2#1": 1}, 1: {"t1#0": 0, "t1#1": 0, "t2#0": 0, "t2#1": 1}}


def exact_distribution(a, b, splits=None):
    """Every resample, enumerated: within each split, every ordered draw of as many trials as it has;
    the statistic straight from its definition (mean over seeds of mean A_s - mean B_s over the drawn
    episodes, x100). Returns {value: probability} in exact fractions."""
    seeds, ids = sorted(a), sorted(a[min(a)])
    split_of = splits or dict.fromkeys(ids, "")
    trials: dict[str, dict[str, list[str]]] = {}
    for e in ids:
        trials.setdefault(split_of[e], {}).setdefault(e.split("#")[0], []).append(e)
    per_split = [list(ts.values()) for ts in trials.values()]
    draws = [itertools.product(ts, repeat=len(ts)) for ts in per_split]
    dist: Counter[Fraction] = Counter()
    total = 0
    for combo in itertools.product(*draws):
        episodes = [e for draw in combo for trial in draw for e in trial]
        diffs = [
            Fraction(sum(a[s][e] for e in episodes) - sum(b[s][e] for e in episodes), len(episodes))
            for s in seeds
        ]
        dist[100 * sum(diffs) / len(seeds)] += 1
        total += 1
    return {v: Fraction(c, total) for v, c in sorted(dist.items())}


def exact_quantile(dist, q):
    """The atom where the cumulative probability first reaches q; asserts q is not near an atom's edge
    (there a Monte Carlo quantile could land on either side)."""
    cum = Fraction(0)
    for v, p in dist.items():
        assert abs(float(cum + p) - q) > 0.01, "q sits on an atom's edge: pick another level"
        cum += p
        if cum >= q:
            return float(v)
    raise AssertionError(q)


def episode_values(a, b):
    ids = sorted(a[min(a)])
    return ids, np.array([np.mean([a[s][e] - b[s][e] for s in a]) for e in ids])


def test_the_hand_case_enumerated():
    # by hand: resampling 2 trials out of 2 gives (t1, t1), (t1, t2), (t2, t1), (t2, t2), equally likely
    dist = exact_distribution(HAND_A, HAND_B)
    assert dist == {-25: Fraction(1, 4), 25: Fraction(1, 2), 75: Fraction(1, 4)}

    r = cmp.clustered_paired_interval(HAND_A, HAND_B)
    assert r["per_seed"] == {0: 50.0, 1: 0.0} and r["diff"] == 25.0
    assert (r["n_trials"], r["n_episodes"]) == (2, 4)
    # the 2.5% and 97.5% points fall inside the atoms -25 and 75 (a quarter of the mass each)
    assert (r["lo"], r["hi"]) == (-25.0, 75.0)
    # at 40% the 30% and 70% points both fall inside the atom 25 (half the mass): the percentile, not
    # the range, is what is reported
    r40 = cmp.clustered_paired_interval(HAND_A, HAND_B, level=0.4)
    assert (r40["lo"], r40["hi"]) == (25.0, 25.0)
    # t-interval of the per-seed differences 50 and 0: mean 25, sd 25·sqrt(2), se 25, t(1) = 12.7062
    assert r["t_lo"] == pytest.approx(25 - 12.706205 * 25, abs=1e-4)
    assert r["t_hi"] == pytest.approx(25 + 12.706205 * 25, abs=1e-4)
    assert (round(r["t_lo"], 2), round(r["t_hi"], 2)) == (-292.66, 342.66)

    # the resampled values are exactly the atoms, in their proportions
    ids, values = episode_values(HAND_A, HAND_B)
    boot = 100 * cmp.clustered_means(values, ids, 20_000, np.random.default_rng(1))
    freq = Counter(boot.tolist())
    assert set(freq) == {-25.0, 25.0, 75.0}
    for v, p in dist.items():
        assert freq[float(v)] / 20_000 == pytest.approx(float(p), abs=0.015)


def scores(ids, bits):
    return {e: int(x) for e, x in zip(ids, bits, strict=True)}


def test_a_stratified_case_with_trials_of_several_sizes_matches_its_enumeration():
    # seen: a trial of 1 episode and one of 3; unseen: trials of 2 and 1; 2 seeds; 16 resamples in all
    ids = ["s1#0", "s2#0", "s2#1", "s2#2", "u1#0", "u1#1", "u2#0"]
    splits = {e: "seen" if e.startswith("s") else "unseen" for e in ids}
    a = {0: scores(ids, "1011101"), 1: scores(ids, "1110001")}
    b = {0: scores(ids, "0001100"), 1: scores(ids, "1000010")}
    dist = exact_distribution(a, b, splits)
    assert sum(dist.values()) == 1 and len(dist) > 4
    r = cmp.clustered_paired_interval(a, b, splits=splits, resamples=20_000, seed=3)
    assert r["n_trials"] == 4 and r["n_episodes"] == 7
    assert r["diff"] == pytest.approx(100 * ((5 - 2) / 7 + (4 - 2) / 7) / 2)
    for level in (0.95, 0.8):
        lo, hi = exact_quantile(dist, (1 - level) / 2), exact_quantile(dist, (1 + level) / 2)
        got = cmp.clustered_paired_interval(a, b, splits=splits, resamples=20_000, seed=3, level=level)
        assert (got["lo"], got["hi"]) == pytest.approx((lo, hi), abs=1e-9), level
    # without the strata, trials move between splits: another distribution
    assert exact_distribution(a, b) != dist


def test_identical_runs_differ_by_exactly_zero():
    rng = np.random.default_rng(0)
    ids = [f"trial_{t}#{k}" for t in range(30) for k in range(3)]
    a = {s: {e: float(rng.random() < 0.5) for e in ids} for s in (0, 1, 2)}
    r = cmp.clustered_paired_interval(a, {s: dict(v) for s, v in a.items()})
    assert (r["diff"], r["lo"], r["hi"], r["t_lo"], r["t_hi"]) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert r["per_seed"] == {0: 0.0, 1: 0.0, 2: 0.0} and r["n_trials"] == 30


def correlated_trials(rng, n_trials, per_trial, p_a, p_b):
    """One outcome per trial, shared by all its episodes (the same scene and goal, other wordings)."""
    trial_a, trial_b = rng.random(n_trials) < p_a, rng.random(n_trials) < p_b
    a = {f"t{t:03d}#{k}": float(trial_a[t]) for t in range(n_trials) for k in range(per_trial)}
    b = {f"t{t:03d}#{k}": float(trial_b[t]) for t in range(n_trials) for k in range(per_trial)}
    return a, b


def test_clustering_widens_the_interval_when_a_trials_episodes_agree():
    a, b = correlated_trials(np.random.default_rng(5), 60, 4, 0.6, 0.4)
    clustered = cmp.clustered_paired_interval({0: a}, {0: b}, seed=1)
    # the same outcomes, each episode its own trial: what resampling episodes would claim
    alone = {e.replace("#", "-") + "#0": v for e, v in a.items()}
    alone_b = {e.replace("#", "-") + "#0": v for e, v in b.items()}
    flat = cmp.clustered_paired_interval({0: alone}, {0: alone_b}, seed=1)
    assert clustered["diff"] == flat["diff"] and (clustered["n_trials"], flat["n_trials"]) == (60, 240)
    width, flat_width = clustered["hi"] - clustered["lo"], flat["hi"] - flat["lo"]
    # 4 perfectly correlated episodes per trial: the honest interval is about sqrt(4) = 2 times wider
    assert 1.6 < width / flat_width < 2.5, (width, flat_width)


def test_one_episode_per_trial_and_one_seed_is_the_paired_bootstrap():
    rng = np.random.default_rng(2)
    a, b = (rng.random(80) < 0.5).astype(float), (rng.random(80) < 0.3).astype(float)
    ids = [f"t{i:03d}#0" for i in range(80)]
    boot = cmp.clustered_means(a - b, ids, 3000, np.random.default_rng(9))
    assert cmp.percentile_interval(boot) == pytest.approx(
        cmp.paired_bootstrap_interval(b, a, 3000, seed=9), abs=1e-12
    )


def test_a_seed_offset_common_to_both_methods_cancels():
    rng = np.random.default_rng(7)
    ids = [f"t{t:02d}#{k}" for t in range(40) for k in range(2)]
    base_a = {e: 0.3 + 0.4 * rng.random() for e in ids}  # PL-like scores in [0, 1]
    base_b = {e: 0.2 + 0.4 * rng.random() for e in ids}
    offset = {0: 0.0, 1: 0.25, 2: -0.15}  # e.g. a layout seed that is easier for every method
    a = {s: {e: v + o for e, v in base_a.items()} for s, o in offset.items()}
    b = {s: {e: v + o for e, v in base_b.items()} for s, o in offset.items()}
    flat = {s: base_a for s in offset}, {s: base_b for s in offset}
    with_offset, without = cmp.clustered_paired_interval(a, b), cmp.clustered_paired_interval(*flat)
    for k in ("diff", "lo", "hi", "t_lo", "t_hi"):
        assert with_offset[k] == pytest.approx(without[k], abs=1e-9), k
    assert with_offset["t_hi"] - with_offset["t_lo"] == pytest.approx(0.0, abs=1e-9)
    # paired the wrong way (A's seed 1 against B's seed 2, ...) the offsets no longer cancel
    shuffled = {0: b[0], 1: b[2], 2: b[1]}
    wrong = cmp.clustered_paired_interval(a, shuffled)
    assert wrong["t_hi"] - wrong["t_lo"] > 100


def test_t_quantile_and_interval_match_the_table():
    table = {1: 12.7062, 2: 4.3027, 3: 3.1824, 4: 2.7764, 9: 2.2622, 29: 2.0452, 100: 1.9840}
    for df, t in table.items():
        assert cmp.t_quantile(df) == pytest.approx(t, abs=1e-4), df
    assert cmp.t_quantile(2, 0.99) == pytest.approx(9.9248, abs=1e-4)
    assert cmp.t_quantile(2) == pytest.approx(math.sqrt(2 * 0.95**2 / (1 - 0.95**2)), rel=1e-12)
    # three seeds 10, 20, 30: mean 20, sd 10, se 10 / sqrt(3), t(2) = 4.3027
    lo, hi = cmp.t_interval([10.0, 20.0, 30.0])
    assert (lo, hi) == pytest.approx((20 - 24.8414, 20 + 24.8414), abs=1e-3)
    assert cmp.t_interval([5.0]) is None and cmp.t_interval([3.0, 3.0]) == (3.0, 3.0)
    with pytest.raises(ValueError, match="df >= 1"):
        cmp.t_quantile(0)


def test_the_committed_round_one_seeds_give_the_issues_t_interval():
    # strong preset, D²PO − DPO on seen, SR: the per-seed differences committed in round one
    result = json.loads((ROOT / "benchmarks/method/results/strong.json").read_text())
    (c,) = [
        c
        for c in result["comparisons"]
        if (c["a"], c["b"], c["split"], c["metric"]) == ("d2po", "dpo", "seen", "sr")
    ]
    lo, hi = cmp.t_interval(c["seed_diffs"])
    assert (round(lo, 1), round(hi, 1)) == (-6.0, 37.0)


def test_one_seed_has_no_t_interval_and_trials_are_named_by_their_id():
    assert cmp.trial_of("trial_T20190907_012345_678901#2") == "trial_T20190907_012345_678901"
    assert cmp.trial_of("plain-id") == "plain-id"
    r = cmp.clustered_paired_interval({3: HAND_A[0]}, {3: HAND_B[0]})
    assert r["per_seed"] == {3: 50.0} and r["t_lo"] is None and r["t_hi"] is None


@pytest.mark.parametrize(
    ("a", "b", "kwargs", "message"),
    [
        (HAND_A, {0: HAND_B[0], 2: HAND_B[1]}, {}, r"seeds are paired, but seed\(s\) \[1, 2\]"),
        (HAND_A, {0: HAND_B[0], 1: {"t1#0": 0}}, {}, "seed 1 of B differs from seed 0 of A in 3 episode"),
        ({0: {"t1#0": float("nan")}}, {0: {"t1#0": 0.0}}, {}, "scores must be finite"),
        ({0: {"t1#0": None}}, {0: {"t1#0": 0.0}}, {}, "scores must be finite"),
        (HAND_A, HAND_B, {"splits": {"t1#0": "seen"}}, "splits names no split for 3 episode"),
        (HAND_A, HAND_B, {"resamples": 0}, "resamples must be at least 1"),
        ({}, {}, {}, "no seeds"),
    ],
)
def test_bad_input_is_one_clear_error(a, b, kwargs, message):
    with pytest.raises(cmp.CompareError, match=message) as info:
        cmp.clustered_paired_interval(a, b, **kwargs)
    assert "\n" not in str(info.value)


def test_ten_thousand_resamples_of_400_trials_and_3_seeds_take_well_under_two_seconds():
    rng = np.random.default_rng(0)
    ids = [f"trial_{t:03d}#{k}" for t in range(400) for k in range(3)]
    a = {s: {e: float(rng.random() < 0.5) for e in ids} for s in range(3)}
    b = {s: {e: float(rng.random() < 0.4) for e in ids} for s in range(3)}
    t0 = time.perf_counter()
    r = cmp.clustered_paired_interval(a, b, resamples=10_000)
    assert time.perf_counter() - t0 < 2.0
    assert r["lo"] < r["diff"] < r["hi"] and (r["n_trials"], r["n_episodes"]) == (400, 1200)
