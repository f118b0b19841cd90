"""Recompute the intervals of the method tables from the committed per-episode outcomes.

    python benchmarks/method/recompute_intervals.py benchmarks/method/results/round2-outcomes.jsonl
    python benchmarks/method/recompute_intervals.py OUTCOMES.jsonl --lr dpo=3e-5 --json
    python benchmarks/method/recompute_intervals.py --round-one benchmarks/method/results/strong.json

OUTCOMES.jsonl holds one line per (method, lr, seed, split, episode): ``{"method", "lr", "seed",
"split", "episode", "success", "pl"}`` (``stats.py`` writes and checks it). For D²PO against DPO and
against SFT-continued, each at its learning rate picked on dev (the highest mean dev SR over seeds, a
tie to the smaller lr; ``--lr METHOD=LR`` overrides), on seen ∪ unseen, seen and unseen, SR and PL, it
prints the difference in points, its trial-clustered, seed-paired 95% bootstrap interval (10,000
resamples, seed 0: ``votabench.scoring.compare.clustered_paired_interval``), the 3-seed t-interval and
the per-seed differences, as one markdown table (``--json``: every number).

Round one committed per-seed summaries only, no per-episode outcomes: ``--round-one RESULTS.json``
recomputes the seeds' t-intervals from them; the trial-clustered interval cannot be recomputed there.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import stats  # noqa: E402


def parse_lr(spec: str) -> tuple[str, float | None]:
    method, sep, value = spec.partition("=")
    if not sep or not method:
        raise argparse.ArgumentTypeError(f"expected METHOD=LR, e.g. dpo=3e-5 (got {spec!r})")
    if value.lower() in ("none", "null"):
        return method, None
    try:
        return method, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{spec!r}: the lr must be a number or none") from None


def parse_pairs(spec: str) -> list[tuple[str, str]]:
    pairs = [tuple(p.split(":")) for p in spec.split(",") if p]
    if not pairs or any(len(p) != 2 or not all(p) for p in pairs):
        raise argparse.ArgumentTypeError(f"expected A:B[,A:B...], e.g. d2po:dpo (got {spec!r})")
    return [(a, b) for a, b in pairs]


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Print the table (or JSON) and return its rows."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("outcomes", nargs="?", type=Path, help="the per-episode outcomes file (JSON lines)")
    ap.add_argument("--round-one", type=Path, metavar="RESULTS.json", help="t-intervals from per-seed rows")
    ap.add_argument("--lr", type=parse_lr, action="append", default=[], metavar="METHOD=LR")
    ap.add_argument("--pairs", type=parse_pairs, default=list(stats.COMPARISONS), metavar="A:B,...")
    ap.add_argument("--resamples", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    ap.add_argument("--json", action="store_true", help="print every number as JSON")
    args = ap.parse_args(argv)
    if (args.outcomes is None) == (args.round_one is None):
        ap.error("give an outcomes file or --round-one RESULTS.json (one of the two)")
    if args.resamples < 1:
        ap.error("--resamples must be at least 1")
    try:
        if args.round_one is not None:
            result = json.loads(args.round_one.read_text())
            rows = stats.seed_t_rows(result, args.pairs)
            picks: dict[str, float | None] = {}
        else:
            outcomes = stats.read_outcomes(args.outcomes)
            picks = {**stats.pick_lrs(outcomes), **dict(args.lr)}
            rows = stats.interval_rows(outcomes, picks, args.pairs, args.resamples, args.seed)
    except KeyError as e:
        sys.exit(f"error: {args.round_one}: a results.json of run_method.py has {e} in it; this one has not")
    except (stats.OutcomesError, OSError, ValueError) as e:
        sys.exit(f"error: {e}")
    if args.json:
        print(json.dumps({"picks": picks, "rows": rows}, indent=2))
    else:
        shown = [f"{stats.METHOD_LABELS.get(m, m)} {lr:g}" for m, lr in picks.items() if lr is not None]
        if shown:
            print("Learning rates (dev-picked unless --lr): " + ", ".join(shown) + "\n")
        print(stats.interval_markdown(rows), end="")
    return rows


if __name__ == "__main__":
    main()
