"""How often do the seed-paired intervals cover a known difference? The simulation behind docs/metrics.md,
"How well do the intervals cover?".

    python benchmarks/method/coverage.py [--sims 1000]

Each simulation draws trials whose annotations share one success probability per method (a shared
difficulty plus a method-by-trial effect, on the logit scale), and 3 seeds that re-draw every outcome;
with ``seed_sd`` > 0 each seed also shifts the difference A − B (a training seed that suits one
method). Per simulation: the trial-clustered, seed-paired interval, the same bootstrap with every
episode its own trial (what resampling episodes claims) and the seeds' t-interval, each checked
against the true difference (the population mean over trials). About half a minute at 1,000 simulations.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from votabench.scoring.compare import clustered_paired_interval


def trial_probabilities(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    base = rng.normal(0, 1.5, n)
    pa = 1 / (1 + np.exp(-(base + rng.normal(0, 1.5, n) + 0.25)))
    pb = 1 / (1 + np.exp(-(base + rng.normal(0, 1.5, n) - 0.25)))
    return pa, pb


def coverage(
    seed_sd: float, sims: int, n_trials: int = 150, per_trial: int = 3, n_seeds: int = 3, seed: int = 11
) -> dict[str, float]:
    """The share of ``sims`` intervals that contain the true difference, for the three intervals."""
    rng = np.random.default_rng(seed)
    pa, pb = trial_probabilities(np.random.default_rng(seed + 1), 2_000_000)
    truth = float(100 * np.mean(pa - pb))
    ids = [f"t{t}#{k}" for t in range(n_trials) for k in range(per_trial)]
    alone = [e.replace("#", "-") + "#0" for e in ids]  # the same episodes, each its own trial
    trial = np.repeat(np.arange(n_trials), per_trial)
    hits = {"clustered": 0, "episode-level": 0, "t over seeds": 0}
    for i in range(sims):
        pa_t, pb_t = trial_probabilities(rng, n_trials)
        a: dict[int, np.ndarray] = {}
        b: dict[int, np.ndarray] = {}
        for s in range(n_seeds):
            shift = rng.normal(0, seed_sd / 100) / 2
            a[s] = (rng.random(len(ids)) < np.clip(pa_t + shift, 0, 1)[trial]).astype(float)
            b[s] = (rng.random(len(ids)) < np.clip(pb_t - shift, 0, 1)[trial]).astype(float)
        for name, keys in (("clustered", ids), ("episode-level", alone)):
            r = clustered_paired_interval(
                {s: dict(zip(keys, v, strict=True)) for s, v in a.items()},
                {s: dict(zip(keys, v, strict=True)) for s, v in b.items()},
                resamples=1000,
                seed=i,
            )
            hits[name] += r["lo"] <= truth <= r["hi"]
            if name == "clustered":
                hits["t over seeds"] += r["t_lo"] <= truth <= r["t_hi"]
    return {k: v / sims for k, v in hits.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sims", type=int, default=1000)
    args = ap.parse_args()
    t0 = time.perf_counter()
    print("| seed effect on A − B (sd, points) | clustered | episode-level | t over seeds |")
    print("|---:|---:|---:|---:|")
    for sd in (0.0, 5.0):
        c = coverage(sd, args.sims)
        print(f"| {sd:g} | " + " | ".join(f"{100 * v:.0f}%" for v in c.values()) + " |")
    print(f"({args.sims} simulations each, {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
