"""Round two of the method experiment (issue 24): a preference stage that can test the paper's claim.

    python benchmarks/method/run_method.py --preset round2 --out method-runs/round2 --seeds 0,1 &
    python benchmarks/method/run_method.py --preset round2 --out method-runs/round2 --seeds 2
    python benchmarks/method/run_method.py --preset round2 --out method-runs/round2   # picks, aggregate

The design and the decision rule were committed to docs/method.md ("Round two: the decision rule, fixed
before any round-two number") before any round-two model was trained; :mod:`verdict` applies the rule.
Presets with ``"round": 2`` (``round2``, ``round2-smoke``) run here; stages, per seed where it says so:

1. ``splits``, ``collect-sft``: as round one (shared by the seeds), with an on-policy slice of its own
   and an enlarged dev slice (the last trials of the shuffled list: disjoint from every training slice).
2. ``s<seed>/model``, ``s<seed>/sft``: S, trained as in ``full-strong``.
3. ``s<seed>/collect-pref``: on-policy tree search with S on the on-policy slice.
4. ``s<seed>/derive-chosen``, ``s<seed>/derive-shared``: the control arms' data (:mod:`derive`).
5. ``s<seed>/<arm>-lr<lr>``: every arm (``arms``) at every learning rate (``lrs``, or the arm's own),
   from S, for one epoch over its data (``max_steps`` derived from the rows and the batch).
6. ``s<seed>/eval-{dev,seen,unseen}/<model>``: S and every model on dev, seen and unseen (the curves).
7. ``pick-lr``: per arm, the learning rate of the best mean dev SR over all seeds (ties: the smaller).
   With ``--seeds`` an invocation waits here while another invocation on the same ``--out`` is alive
   and dev is incomplete; with none alive it stops and says so (rerun to go on).
8. ``s<seed>/eval-{seen,unseen}-template/<model>``: S and each arm's picked model with templated goals.
9. ``aggregate`` (an invocation over all seeds): ``results.json``, ``outcomes.jsonl``, ``table.md``,
   ``curves.png``, and the verdict of the pre-registered rule.

Invocations on one ``--out`` share the work: each stage runs under a lock file of its own, and an
invocation skips a stage another one holds (and whatever needs its outputs), then comes back to it. So
``--seeds 1,2,0`` beside ``--seeds 2,0,1`` keeps both cores busy to the end, whichever seed is
slower; an invocation given every seed (in any order) also writes the aggregate.

The primary arms (DPO, D²PO, SFT-continued) are trained and evaluated before the others, so a stopped
run has the primary endpoint's models first. Every stage is skipped when complete and resumes when
partial (collections and evaluations where they stopped, training from its last checkpoint).
"""

from __future__ import annotations

import dataclasses
import fcntl
import gzip
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import derive
import stats
import verdict as rule
from run_method import Pipeline, _read_json, _write_json

PRIMARY = ("dpo", "d2po", "sft-cont")
METHODS = ("sft", "dpo", "d2po")
DATA = ("onpolicy", "chosen", "shared")
POLL_S = 30.0


@dataclass(frozen=True)
class Arm:
    """One trained method of round two: a trainer, the data it reads, its options and learning rates."""

    name: str
    method: str
    data: str
    lrs: tuple[float, ...]
    lam: float | None = None
    options: tuple[tuple[str, Any], ...] = ()

    def key(self, lr: float) -> str:
        return f"{self.name}-lr{lr:g}"


def parse_arms(preset: dict[str, Any]) -> list[Arm]:
    """The preset's ``arms`` (name -> method, data, optional lambda, options, lrs), checked."""
    arms = []
    for name, a in preset["arms"].items():
        if a["method"] not in METHODS or a["data"] not in DATA:
            raise SystemExit(f"error: arm {name!r}: method one of {METHODS}, data one of {DATA}")
        lrs = tuple(float(x) for x in a.get("lrs", preset["lrs"]))
        if not lrs or len(set(lrs)) != len(lrs):
            raise SystemExit(f"error: arm {name!r}: give distinct learning rates")
        arms.append(
            Arm(name, a["method"], a["data"], lrs, a.get("lambda"), tuple(a.get("options", {}).items()))
        )
    missing = [m for m in PRIMARY if m not in {a.name for a in arms}]
    if missing:
        raise SystemExit(f"error: the pre-registered rule needs the arms {', '.join(missing)}")
    return sorted(arms, key=lambda a: a.name not in PRIMARY)  # the primary endpoint's arms first


def pick_lr(dev_sr: dict[float, float]) -> float:
    """The learning rate of the best mean dev SR; a tie goes to the smaller learning rate."""
    best = max(dev_sr.values())
    return min(lr for lr, sr in dev_sr.items() if sr >= best - 1e-9)


def trainer_options() -> set[str]:
    from votabench_d2po.options import DPOOptions, option_names

    return set(option_names(DPOOptions))


def has_goal_wording() -> bool:
    from votabench.runs.runspec import RunConfig

    return "goal_wording" in {f.name for f in dataclasses.fields(RunConfig)}


class Round2(Pipeline):
    def __init__(self, preset: dict[str, Any], out: Path, name: str) -> None:
        super().__init__(preset, out, name)
        self.arms = parse_arms(preset)
        # Options the trainer does not have yet (another issue-24 change adds state_length_norm): that
        # arm is left out, said so in the results, rather than failing the run.
        known = trainer_options()
        self.skipped: dict[str, str] = {}
        for arm in self.arms:
            unknown = [k for k, _ in arm.options if k not in known]
            if unknown:
                self.skipped[arm.name] = f"the trainer has no option {', '.join(unknown)}"
        self.arms = [a for a in self.arms if a.name not in self.skipped]
        self.templated = bool(preset["eval"].get("templated", True))
        if self.templated and not has_goal_wording():
            self.templated = False
            self.skipped["templated goals"] = "RunConfig has no goal_wording"
        for what, why in self.skipped.items():
            print(f"[skip] {what}: {why}", flush=True)
        # Held while this invocation lives: another one on the same --out sees that it is alive.
        inv = out / ".invocations"
        inv.mkdir(exist_ok=True)
        # One file per invocation (not per process: flock locks belong to the open file, so a second
        # Round2 in one process must not wait on the first's).
        self._alive_path = inv / f"{os.getpid()}-{time.time_ns()}.lock"
        self._alive = open(self._alive_path, "w")  # noqa: SIM115  (held until exit)
        fcntl.flock(self._alive, fcntl.LOCK_EX)

    # ---------------------------------------------------------------------------------------- models
    def models(self) -> list[tuple[str, Arm | None, float | None]]:
        """(key, arm, lr) of S and of every trained model."""
        return [("S", None, None)] + [(a.key(lr), a, lr) for a in self.arms for lr in a.lrs]

    def data_dir(self, seed: int, arm: Arm) -> Path:
        name = {"onpolicy": "pref", "chosen": "chosen", "shared": "shared"}[arm.data]
        return self.out / "data" / f"{name}-seed{seed}"

    def epoch(self, arm: Arm, data: Path) -> dict[str, Any]:
        """The optimizer steps of one epoch of ``arm`` over ``data``, and the rows they cover."""
        from votabench_d2po.sampler import split_counts

        from votabench.runs.training_data import PAIR_FILES, SFT_FILE

        t = self.p["pref"]
        mb, accum = t["micro_batch_size"], t["batch_size"] // t["micro_batch_size"]
        n_a, n_s = (derive.count_rows(data / PAIR_FILES[k]) for k in ("action", "state"))
        if arm.method == "sft":
            rows = {"sft_rows": derive.count_rows(data / SFT_FILE)}
            micro = math.ceil(rows["sft_rows"] / mb)
        elif arm.method == "dpo":
            rows = {"action_pairs": n_a}
            micro = math.ceil(n_a / mb)
        else:  # D²PO's sampler: every micro-batch holds both kinds in proportion; an epoch visits each once
            a, s = split_counts(n_a, n_s, mb, None)
            rows = {"action_pairs": n_a, "state_pairs": n_s, "per_batch": {"action": a, "state": s}}
            micro = max(math.ceil(n_a / a) if a else 0, math.ceil(n_s / s) if s else 0)
        return {"epoch": {**rows, "max_steps": max(1, math.ceil(micro / accum))}}

    # ---------------------------------------------------------------------------------------- stages
    def derive_data(self, seed: int, pref: Path, sft_data: Path) -> None:
        uses = {a.data for a in self.arms}
        if "chosen" in uses:
            out = self.out / "data" / f"chosen-seed{seed}"
            self.stage(
                f"s{seed}/derive-chosen",
                derive.is_complete(out),
                lambda: print(f"  {derive.chosen_answers(pref, out)}", flush=True),
            )
        if "shared" in uses:
            out = self.out / "data" / f"shared-seed{seed}"
            cfg = self.p["shared_source"]
            seed_text = f"{cfg['seed']}:{seed}"

            def shared() -> None:
                print(f"  {derive.shared_source(sft_data, out, int(cfg['pairs']), seed_text)}", flush=True)

            self.stage(f"s{seed}/derive-shared", derive.is_complete(out), shared)

    def train_arm(self, seed: int, arm: Arm, lr: float) -> bool:
        data = self.data_dir(seed, arm)
        info = self.epoch(arm, data)
        t = {**self.p["pref"], "lr": lr, "max_steps": info["epoch"]["max_steps"]}
        key = arm.key(lr)
        return self.train(
            f"s{seed}/{key}",
            arm.method,
            self.ckpt(seed, "S"),
            data,
            self.ckpt(seed, key),
            t,
            seed,
            lam=arm.lam,
            extra=dict(arm.options),
            info=info,
        )

    def evaluate(self, seed: int, keys: list[str]) -> None:
        for split in ["dev", *self.p["eval"]["splits"]]:
            for key in keys:
                self.eval_one(seed, key, split)

    def per_seed(self, seed: int, splits: dict[str, list[str]], sft_data: Path) -> None:
        """One pass over a seed's stages; a stage another invocation holds is skipped for now, and so is
        everything after it that needs its outputs (S, the on-policy data, the derived data)."""
        S = self.build_s(seed, sft_data)
        if not self.train_done(S):
            return
        pref = self.collect_pref(seed, splits, S)
        if not self.collect_done(pref, len(splits["pref"])):
            return
        self.derive_data(seed, pref, sft_data)
        if not all(derive.is_complete(self.data_dir(seed, a)) for a in self.arms if a.data != "onpolicy"):
            return
        for primary in (True, False):
            arms = [a for a in self.arms if (a.name in PRIMARY) == primary]
            for arm in arms:
                for lr in arm.lrs:
                    self.train_arm(seed, arm, lr)
            self.evaluate(seed, (["S"] if primary else []) + [a.key(lr) for a in arms for lr in a.lrs])

    # ---------------------------------------------------------------------------------------- picks
    def dev_complete(self) -> bool:
        return all(
            self.eval_done(self.eval_dir(s, key, "dev"))
            for s in self.all_seeds
            for key, _, _ in self.models()
        )

    def others_alive(self) -> bool:
        """Whether another invocation on this ``--out`` is running (it holds its lock file)."""
        for path in (self.out / ".invocations").glob("*.lock"):
            if path == self._alive_path:
                continue
            with open(path, "a") as fh:
                try:
                    fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    return True
                path.unlink(missing_ok=True)  # an ended invocation's file
                fcntl.flock(fh, fcntl.LOCK_UN)
        return False

    def until_done(self, one_pass: Callable[[], object]) -> bool:
        """Run ``one_pass`` again while it leaves stages to another live invocation (several invocations
        may share the seeds: each takes the stages nobody holds). False if one is left with nobody on it."""
        while True:
            self.deferred = set()
            one_pass()
            if not self.deferred:
                self.quiet = False
                return True
            if not self.others_alive():
                print(f"left undone, with no other invocation running: {sorted(self.deferred)}", flush=True)
                self.quiet = False
                return False
            self.quiet = True
            time.sleep(POLL_S)

    def wait_for_dev(self) -> bool:
        """True once every seed's dev evaluations are complete; waits while another invocation runs."""
        said = False
        while not self.dev_complete():
            if not self.others_alive():
                return False
            if not said:
                print(
                    "waiting for the other invocation's dev evaluations (the learning-rate picks need "
                    "every seed)",
                    flush=True,
                )
                said = True
            time.sleep(POLL_S)
        return True

    def pick_lrs(self) -> dict[str, Any]:
        """Per arm, the mean dev SR over all seeds of each learning rate, and the pick."""
        table: dict[str, Any] = {}
        for arm in self.arms:
            dev = {lr: stats.mean_std(self.srs(arm.key(lr), "dev", self.all_seeds))[0] for lr in arm.lrs}
            table[arm.name] = {"lr": pick_lr(dev), "dev_sr": {f"{lr:g}": sr for lr, sr in dev.items()}}
        rec = {"status": "done", "picks": table, "rule": "best mean dev SR over seeds; ties: the smaller lr"}
        if (self.stages.get("pick-lr") or {}).get("picks") != table:
            self.record("pick-lr", rec)
        return table

    def picked(self, picks: dict[str, Any]) -> list[str]:
        return ["S"] + [a.key(picks[a.name]["lr"]) for a in self.arms]

    # ---------------------------------------------------------------------------------------- run
    def run(self) -> dict[str, Any]:
        t_all = time.perf_counter()
        splits, sft_data = self.shared_stages()
        if len(splits["dev"]) < self.p["split"].get("min_dev_episodes", 0):
            raise SystemExit(f"error: dev has {len(splits['dev'])} episodes, fewer than min_dev_episodes")

        def training_and_evals() -> None:
            for seed in self.seeds:
                self.per_seed(seed, splits, sft_data)

        if not self.until_done(training_and_evals):
            return {}
        if not self.wait_for_dev():
            print(
                "dev is not evaluated for every seed yet and no other invocation is running: run the other "
                "seeds, then rerun",
                flush=True,
            )
            return {}
        picks = self.pick_lrs()
        if self.templated:
            templated = [(seed, key, split) for seed in self.seeds for split in self.p["eval"]["splits"]
                         for key in self.picked(picks)]  # fmt: skip
            if not self.until_done(lambda: [self.eval_one(*t, goal_wording="template") for t in templated]):
                return {}
        if sorted(self.seeds) != sorted(self.all_seeds):
            print("done for the seeds given; rerun without --seeds (or with all of them) to aggregate",
                  flush=True)  # fmt: skip
            return {}
        with self.claim("aggregate") as mine:
            if not mine:
                print("another invocation is writing the aggregate", flush=True)
                return {}
            return self.write_results(picks, time.perf_counter() - t_all)

    # ---------------------------------------------------------------------------------------- results
    def labels(self) -> list[str]:
        """The run labels evaluated: dev, the splits, and the splits with templated goals."""
        splits = list(self.p["eval"]["splits"])
        return ["dev", *splits, *([f"{s}-template" for s in splits] if self.templated else [])]

    def evaluated(
        self, picks: dict[str, Any], primary: bool = False
    ) -> list[tuple[str, str, float | None, str]]:
        """(method, model key, lr, run label) of every evaluation of the design (``primary``: only the
        primary endpoint's arms on dev and the human-goal splits)."""
        out = []
        chosen = set(self.picked(picks)) if not primary else set()
        labels = ["dev", *self.p["eval"]["splits"]] if primary else self.labels()
        for key, arm, lr in self.models():
            if primary and (arm is None or arm.name not in PRIMARY):
                continue
            for label in labels:
                if label.endswith("-template") and key not in chosen:
                    continue
                out.append((arm.name if arm else "S", key, lr, label))
        return out

    def outcomes(self, picks: dict[str, Any], primary: bool = False) -> list[dict[str, Any]]:
        """Per-episode outcomes (success 0/1, PL in [0, 1] or None) of every evaluation and seed."""
        from votabench.runs.rundir import read_episodes
        from votabench.scoring.metrics import episode_pl

        rows = []
        for method, key, lr, label in self.evaluated(picks, primary):
            for seed in self.all_seeds:
                records, _ = read_episodes(self.eval_dir(seed, key, label))
                for r in records:
                    pl = episode_pl(r)
                    rows.append(
                        {
                            "method": method,
                            "lr": lr,
                            "seed": seed,
                            "split": label,
                            "episode": r.episode_id,
                            "success": int(bool(r.success)),
                            "pl": None if pl is None else round(pl, 6),
                        }
                    )
        return rows

    def comparisons(self, outcomes: list[dict[str, Any]], picks: dict[str, Any]) -> dict[str, Any]:
        """The verdict and the descriptive intervals (all at the picked learning rates)."""
        try:
            # Lazy until issue 24's statistics land (votabench.scoring.compare.clustered_paired_interval):
            # without it the aggregate is written with no verdict and says why.
            from votabench.scoring.compare import clustered_paired_interval  # noqa: F401
        except ImportError as e:
            return {
                "verdict": {"computed": False, "reason": f"no clustered interval yet ({e})"},
                "descriptive": [],
            }
        n = int(self.p.get("bootstrap", {}).get("n", rule.RESAMPLES))
        lr = {a: picks[a]["lr"] for a in picks}
        splits = list(self.p["eval"]["splits"])
        verdict_pairs = [(rule.METHOD, c) for c in rule.COMPARATORS]
        pairs = verdict_pairs + [(m, "S") for m in PRIMARY]
        pairs += [
            (a, b)
            for a, b in (
                ("d2po-norm", "d2po"),
                ("d2po-shared", "d2po"),
                ("sft-chosen", "sft-cont"),
                ("sft-chosen", "dpo"),
            )
            if a in lr and b in lr
        ]
        descriptive = []
        for a, b in pairs:
            views = [([s], "success") for s in splits] + [(splits, "pl")]
            if (a, b) not in verdict_pairs:
                views.insert(0, (splits, "success"))
            if self.templated:
                views.append(([f"{s}-template" for s in splits], "success"))
            for view, metric in views:
                descriptive.append(rule.interval(outcomes, (a, lr.get(a)), (b, lr.get(b)), view, metric, n))
        return {"verdict": rule.verdict(outcomes, lr, resamples=n), "descriptive": descriptive}

    def primary_verdict(self) -> dict[str, Any]:
        """The pre-registered verdict as soon as the primary endpoint's evaluations are complete for every
        seed (DPO, D²PO, SFT-continued at every lr on dev, seen and unseen): the rule reads nothing else,
        and each arm's lr pick reads only that arm's dev runs, so this is the verdict the aggregate will
        write. Runs no stage; writes ``verdict.json``."""
        arms = [a for a in self.arms if a.name in PRIMARY]
        missing = [
            f"s{seed}/eval-{label}/{key}"
            for _, key, _, label in self.evaluated({}, primary=True)
            for seed in self.all_seeds
            if not self.eval_done(self.eval_dir(seed, key, label))
        ]
        if missing:
            raise SystemExit(
                f"error: the primary endpoint needs {len(missing)} more evaluation(s), e.g. {missing[:3]}"
            )
        picks: dict[str, Any] = {}
        for arm in arms:
            dev = {lr: stats.mean_std(self.srs(arm.key(lr), "dev", self.all_seeds))[0] for lr in arm.lrs}
            picks[arm.name] = {"lr": pick_lr(dev), "dev_sr": {f"{lr:g}": sr for lr, sr in dev.items()}}
        n = int(self.p.get("bootstrap", {}).get("n", rule.RESAMPLES))
        outcomes = self.outcomes(picks, primary=True)
        result: dict[str, Any] = {
            "preset": self.name,
            "dev_picks": picks,
            "verdict": rule.verdict(outcomes, {a: picks[a]["lr"] for a in picks}, resamples=n),
            "n_outcomes": len(outcomes),
        }
        _write_json(self.out / "verdict.json", result)
        stats.write_outcomes(self.out / "outcomes-primary.jsonl", outcomes)
        print(result["verdict"]["statement"], flush=True)
        return result

    def write_results(self, picks: dict[str, Any], wall_s: float) -> dict[str, Any]:
        t0 = time.perf_counter()
        rows = []
        for method, key, lr, label in self.evaluated(picks):
            for seed in self.all_seeds:
                row = self.summary_row(method, key, seed, label)
                rows.append({**row, "lr": lr, "model": key})
        outcomes = self.outcomes(picks)
        stats.write_outcomes(self.out / "outcomes.jsonl", outcomes)
        union = union_sr(outcomes, list(self.p["eval"]["splits"]))
        comparisons = self.comparisons(outcomes, picks)
        self.record("aggregate", {"status": "done", "seconds": round(time.perf_counter() - t0, 1)})
        result = {
            "preset": self.name,
            "config": self.p,
            "rows": rows,
            "seen_unseen_sr": union,
            "summary": summary(rows, union),
            "dev_picks": picks,
            "verdict": comparisons["verdict"],
            "comparisons": comparisons["descriptive"],
            "skipped": self.skipped,
            "data": self.data_sizes(),
            "stage_times": {k: v.get("seconds") for k, v in self.stages.items() if "seconds" in v},
            "stage_totals": stage_totals(self.stages),
            "stages": self.stages,
            "wall_s_this_invocation": round(wall_s, 1),
        }
        _write_json(self.out / "results.json", result)
        (self.out / "table.md").write_text(markdown(result))
        plot_curves(result, self.out / "curves.png")
        print(f"wrote {self.out / 'results.json'}, outcomes.jsonl, table.md, curves.png", flush=True)
        if result["verdict"].get("computed"):
            print(result["verdict"]["statement"], flush=True)
        return result

    def data_sizes(self) -> dict[str, Any]:
        """Each collection's totals, each derived folder's record, and each model's epoch."""
        out: dict[str, Any] = {}
        for d in sorted(p for p in (self.out / "data").iterdir() if p.is_dir()):
            derived = _read_json(d / derive.DERIVED)
            if derived is not None:
                out[d.name] = derived
                continue
            s = _read_json(d / "collect" / "summary.json") or {}
            keys = ("n_episodes", "n_success", "n_sft", "n_action_pairs", "n_state_pairs", "nodes", "wall_s")
            out[d.name] = {k: s.get(k) for k in keys}
        out["epochs"] = {k: v["epoch"] for k, v in self.stages.items() if "epoch" in v}
        return out


def _publish(record: dict[str, Any], outcomes_src: Path, dest: Path, name: str, suffix: str) -> list[Path]:
    """Write ``record`` as ``dest/<name><suffix>.json`` beside its outcomes, gzipped byte-reproducibly
    (no name, no time in the header) as ``<name>[-primary]-outcomes.jsonl.gz``, with where they are and
    the command that recomputes the intervals from them."""
    dest.mkdir(parents=True, exist_ok=True)
    kind = "-primary" if suffix else ""
    outcomes = dest / f"{name}{kind}-outcomes.jsonl.gz"
    with open(outcomes, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz:
        gz.write(outcomes_src.read_bytes())
    record = {
        **record,
        "outcomes_file": outcomes.name,
        "recompute": f"python benchmarks/method/recompute_intervals.py {dest.name}/{outcomes.name}",
    }
    _write_json(dest / f"{name}{suffix}.json", record)
    return [dest / f"{name}{suffix}.json", outcomes]


def _said(paths: list[Path]) -> list[Path]:
    for path in paths:
        print(f"published {path}", flush=True)
    return paths


def publish_verdict(out: Path, dest: Path, name: str) -> list[Path]:
    """Copy the early verdict (``--verdict-only``) into ``dest``: ``<name>-verdict.json`` and the primary
    arms' outcomes ``<name>-primary-outcomes.jsonl.gz``, from which ``recompute_intervals.py`` gives the
    verdict's intervals."""
    verdict = _read_json(out / "verdict.json")
    if not verdict:
        raise SystemExit(f"error: {out} has no verdict.json yet: run --verdict-only first")
    return _said(_publish(verdict, out / "outcomes-primary.jsonl", dest, name, "-verdict"))


def publish(out: Path, dest: Path, name: str) -> list[Path]:
    """Copy an aggregated run's results into ``dest`` for committing: ``<name>.json`` (results.json, with
    where its outcomes are), ``<name>-outcomes.jsonl.gz`` (byte-reproducible gzip), ``<name>.md`` and
    ``<name>-curves.png``. ``recompute_intervals.py DEST/<name>-outcomes.jsonl.gz`` then gives every
    interval of the tables from the repository alone."""
    result = _read_json(out / "results.json")
    if not result:
        raise SystemExit(f"error: {out} has no results.json yet: the aggregate has not run")
    paths = _publish(result, out / "outcomes.jsonl", dest, name, "")
    for src, target in (("table.md", f"{name}.md"), ("curves.png", f"{name}-curves.png")):
        shutil.copyfile(out / src, dest / target)
        paths.append(dest / target)
    return _said(paths)


def union_sr(outcomes: list[dict[str, Any]], splits: list[str]) -> list[dict[str, Any]]:
    """SR (%) over the episodes of ``splits`` together, per model and seed (the primary endpoint's view)."""
    acc: dict[tuple[str, Any, int], list[int]] = {}
    for o in outcomes:
        if o["split"] in splits:
            acc.setdefault((o["method"], o["lr"], o["seed"]), []).append(o["success"])
    return [
        {
            "method": m,
            "lr": lr,
            "seed": s,
            "split": "+".join(splits),
            "sr": 100 * sum(v) / len(v),
            "n": len(v),
        }
        for (m, lr, s), v in sorted(acc.items(), key=lambda x: (x[0][0], x[0][1] or 0, x[0][2]))
    ]


def summary(rows: list[dict[str, Any]], union: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean ± std over seeds of SR and PL per method, learning rate and run label."""
    groups: dict[tuple[str, Any, str], list[dict[str, Any]]] = {}
    for r in [*rows, *union]:
        groups.setdefault((r["method"], r["lr"], r["split"]), []).append(r)
    out = []
    for (m, lr, split), rs in groups.items():
        entry: dict[str, Any] = {"method": m, "lr": lr, "split": split, "n_seeds": len(rs)}
        for metric in ("sr", "pl"):
            vals = [r[metric] for r in rs if r.get(metric) is not None]
            entry[metric] = stats.mean_std(vals) if vals else None
        out.append(entry)
    return out


def stage_totals(stages: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Seconds per kind of stage (seeds and learning rates together): what the budget estimated."""
    out: dict[str, dict[str, float]] = {}
    for key, rec in stages.items():
        if "seconds" not in rec:
            continue
        parts = key.split("/")
        kind = "/".join(parts[1:]) if parts[0].startswith("s") and parts[0][1:].isdigit() else key
        if kind.startswith("eval-"):
            kind = kind.split("/")[0]
        kind = kind.split("-lr")[0]
        cell = out.setdefault(kind, {"runs": 0, "seconds": 0.0})
        cell["runs"] += 1
        cell["seconds"] = round(cell["seconds"] + rec["seconds"], 1)
    return out


def _ms(ms: Any) -> str:
    return "–" if not ms else f"{ms[0]:.2f} ± {ms[1]:.2f}"


def _iv(c: dict[str, Any]) -> str:
    t = "" if c.get("t_lo") is None else f" (t: [{c['t_lo']:+.2f}, {c['t_hi']:+.2f}])"
    return f"{c['diff']:+.2f} [{c['lo']:+.2f}, {c['hi']:+.2f}]{t}"


def markdown(result: dict[str, Any]) -> str:
    labels = rule.LABELS
    entries = {(e["method"], e["lr"], e["split"]): e for e in result["summary"]}
    splits = list(result["config"]["eval"]["splits"])
    union = "+".join(splits)
    lines = [f"# benchmarks/method, preset `{result['preset']}` (round two)", ""]
    v = result["verdict"]
    lines += [
        "## Verdict (the pre-registered rule, docs/method.md)",
        "",
        v["statement"] if v.get("computed") else f"Not computed: {v['reason']}.",
        "",
    ]
    if v.get("computed"):
        lines += [
            "| difference (SR points, seen ∪ unseen) | clustered interval (t-interval) | per seed |",
            "|:---|:---|:---|",
        ]
        for c in v["intervals"].values():
            per = ", ".join(f"{x:+.2f}" for x in c["per_seed"].values())
            lines.append(
                f"| {labels[c['a']]} (lr {c['a_lr']:g}) − {labels[c['b']]} (lr {c['b_lr']:g}) "
                f"| {_iv(c)} | {per} |"
            )
        lines.append("")
    lines += [
        "## Every learning rate (SR mean ± std over seeds; dev picks the learning rate)",
        "",
        f"| method | lr | dev | {' | '.join(splits)} | {union} | picked |",
        "|:---|---:|" + "---:|" * (len(splits) + 2) + ":---:|",
    ]
    methods = sorted(
        {(e["method"], e["lr"]) for e in result["summary"]},
        key=lambda m: (m[0] != "S", m[0] not in PRIMARY, m[0], m[1] or 0),
    )
    for m, lr in methods:
        cells = [_ms((entries.get((m, lr, s)) or {}).get("sr")) for s in ["dev", *splits, union]]
        pick = "✓" if m in result["dev_picks"] and result["dev_picks"][m]["lr"] == lr else ""
        lines.append(
            f"| {labels.get(m, m)} | {'–' if lr is None else f'{lr:g}'} | "
            + " | ".join(cells)
            + f" | {pick} |"
        )
    lines.append("")
    templ = [s for s in (f"{x}-template" for x in splits) if any(k[2] == s for k in entries)]
    if templ:
        title = "## Templated goals (picked models: human goals vs the template wording of the same goals)"
        lines += [
            title,
            "",
            "| method | lr | " + " | ".join(f"{s} human | {s} template" for s in splits) + " |",
            "|:---|---:|" + "---:|" * (2 * len(splits)),
        ]
        for m, lr in methods:
            if (m, lr, templ[0]) not in entries:
                continue
            cells = [
                _ms((entries.get((m, lr, x)) or {}).get("sr")) for s in splits for x in (s, f"{s}-template")
            ]
            lines.append(
                f"| {labels.get(m, m)} | {'–' if lr is None else f'{lr:g}'} | " + " | ".join(cells) + " |"
            )
        lines.append("")
    if result["comparisons"]:
        lines += [
            "## Descriptive differences (picked learning rates; clustered interval, t-interval)",
            "",
            "| difference | episodes of | metric | value |",
            "|:---|:---|:---|:---|",
        ]
        for c in result["comparisons"]:
            lines.append(
                f"| {labels.get(c['a'], c['a'])} − {labels.get(c['b'], c['b'])} | {'+'.join(c['splits'])} "
                f"| {c['metric']} | {_iv(c)} |"
            )
        lines.append("")
    if result["skipped"]:
        lines += ["## Left out", ""] + [f"* {k}: {why}" for k, why in result["skipped"].items()] + [""]
    lines += [
        "## Data",
        "",
        "```json",
        json.dumps(result["data"], indent=1),
        "```",
        "",
        "## Stage times (s, seeds and learning rates together)",
        "",
        "| stage | runs | seconds |",
        "|:---|---:|---:|",
    ]
    for k, cell in result["stage_totals"].items():
        lines.append(f"| {k} | {cell['runs']} | {cell['seconds']} |")
    return "\n".join(lines) + "\n"


def plot_curves(result: dict[str, Any], path: Path) -> None:
    """SR against learning rate per method: dev and seen ∪ unseen (mean ± std over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    union = "+".join(result["config"]["eval"]["splits"])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, split in zip(axes, ("dev", union), strict=True):
        by_method: dict[str, list[tuple[float, Any]]] = {}
        for e in result["summary"]:
            if e["split"] == split and e["sr"]:
                by_method.setdefault(e["method"], []).append((e["lr"], e["sr"]))
        for m, pts in sorted(by_method.items()):
            if m == "S":
                ax.axhline(pts[0][1][0], color="grey", ls="--", label="S")
                continue
            pts.sort()
            ax.errorbar(
                [p[0] for p in pts],
                [p[1][0] for p in pts],
                yerr=[p[1][1] for p in pts],
                marker="o",
                capsize=3,
                label=rule.LABELS.get(m, m),
            )
        ax.set_xscale("log")
        ax.set_xlabel("learning rate")
        ax.set_ylabel("SR (%)")
        ax.set_title(f"{split}: SR (mean ± std over seeds)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
