"""Does world modeling make a better planner here? The D²PO method end to end, small, on CPU.

    python benchmarks/method/run_method.py --preset smoke --out /tmp/method-smoke
    python benchmarks/method/run_method.py --preset full --out method-runs/full
    python benchmarks/method/run_method.py --preset full-strong --out method-runs/strong --seeds 0,1 &
    python benchmarks/method/run_method.py --preset full-strong --out method-runs/strong --seeds 2

Presets (presets.json): ``smoke`` (the test), ``full``, ``full-sweep`` (more D²PO models, picked on
dev), ``s-scale`` (S alone, ``"only_s": true``) and ``full-strong`` (full-sweep from a stronger S,
with DPO learning-rate controls). ``--seeds`` runs a subset of the seeds, one invocation per core on
one ``--out``; a last invocation without it picks D²PO (dev) and aggregates.

Every stage is one public ``votabench`` API call, the one behind a command (``tiny-model``,
``collect``, ``train``, ``eval``, ``submit``, ``leaderboard verify``), run in this process: torch and
transformers are imported once, not once per stage (on this shared 2-core machine an import alone
takes up to 25 s of wall time). The equivalent command line of each stage is recorded in
``stages.json``, so any stage can be rerun by hand. Stages (per seed where it says so):

1. ``splits``: train episodes split by trial into SFT / on-policy / held-out (dev) slices.
2. ``collect-sft``: tree search with the ``noisy-expert`` sampler and the ``oracle`` judge (shared).
3. ``model`` (per seed): a Qwen2 of the preset's size, initialised randomly from the seed.
4. ``sft`` (per seed): SFT from scratch -> checkpoint S.
5. ``collect-pref`` (per seed): on-policy tree search with S itself as the sampler (K, T of the
   paper), batched over episodes, on train episodes not used in 2.
6. ``dpo``, ``d2po-l<λ>``, ``sft-cont`` (per seed): from S with the same pairs, steps, learning rate
   and batch size; DPO on action pairs (λ = 0), D²PO on action + state pairs, SFT-continued on the
   chosen answers.
7. ``eval-dev`` (per seed and model): the held-out train slice; D²PO's λ is picked there (one λ for all
   seeds, by mean SR), never on seen/unseen.
8. ``eval`` (per seed and model): seen and unseen through ``votabench eval --policy hf``.
9. ``submit`` (per seed and model): a leaderboard submission, checked by ``leaderboard verify``.
10. ``aggregate``: ``results.json``, ``table.md``, ``plot.png``.

Resumable: a stage whose outputs exist and are complete is skipped; an interrupted collection or
evaluation resumes where it stopped (``--resume``). Stage times are recorded in ``stages.json`` and
copied into ``results.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import stats  # noqa: E402

METHOD_LABELS = {"S": "SFT (S)", "sft-cont": "SFT-continued", "dpo": "DPO", "d2po": "D²PO"}


# ------------------------------------------------------------------------------------------ config
def load_preset(name: str, path: Path = HERE / "presets.json") -> dict[str, Any]:
    presets = json.loads(path.read_text())
    if name not in presets or name.startswith("_"):
        names = ", ".join(k for k in presets if not k.startswith("_"))
        raise SystemExit(f"error: unknown preset {name!r}; use one of {names}")
    return presets[name]


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
    tmp.replace(path)


def has_weights(folder: Path) -> bool:
    """Whether a checkpoint folder holds its weights (full or adapter, safetensors or torch)."""
    names = ("model*.safetensors", "pytorch_model*.bin", "adapter_model.*")
    return any(any(folder.glob(n)) for n in names)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


# ------------------------------------------------------------------------------------------ pipeline
class Pipeline:
    def __init__(self, preset: dict[str, Any], out: Path, name: str) -> None:
        self.p = preset
        self.name = name
        self.out = out
        self.out.mkdir(parents=True, exist_ok=True)
        self.stages_path = out / "stages.json"
        self.stages: dict[str, Any] = _read_json(self.stages_path) or {}
        self.seeds: list[int] = list(preset["seeds"])
        self.all_seeds: list[int] = list(preset.get("all_seeds", self.seeds))  # --seeds: the preset's own
        os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
        for var in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE", "VOTABENCH_OFFLINE"):
            os.environ.setdefault(var, "1")
        import torch

        # Stages another invocation holds (see ``stage``): a pass that left any is run again.
        self.deferred: set[str] = set()
        self._said_busy: set[str] = set()
        self.quiet = False  # passes after the first do not list the stages found done again
        torch.set_num_threads(int(preset["threads"]))  # fp32 on 1-2 shared cores: more threads only contend

    def record(self, key: str, rec: dict[str, Any]) -> None:
        """Set one stage's record in ``stages.json``, merged under a lock with what is on disk: two
        invocations on one ``--out`` with different ``--seeds`` (one per core) keep each other's
        records."""
        import fcntl

        with open(self.out / ".stages.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            self.stages = {**(_read_json(self.stages_path) or {}), key: rec}
            _write_json(self.stages_path, self.stages)

    @contextlib.contextmanager
    def claim(self, key: str) -> Iterator[bool]:
        """Hold stage ``key``'s lock file while it runs: yields False, at once, while another invocation
        on the same ``--out`` holds it. Several invocations can then share one seed's stages; the lock
        goes with its process, however that ends."""
        import fcntl

        locks = self.out / ".locks"
        locks.mkdir(exist_ok=True)
        with open(locks / f"{key.replace('/', '__')}.lock", "w") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                yield False
                return
            try:
                yield True
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def _found_done(self, key: str) -> None:
        rec = self.stages.get(key) or {}
        if rec.get("status") != "done":
            self.record(key, {**rec, "status": "done", "note": "outputs found complete"})
        if not self.quiet:
            print(f"[skip] {key}", flush=True)

    def stage(self, key: str, done: bool | Callable[[], bool], work: Any, cli: Sequence[Sequence[Any]] = (),
              info: dict[str, Any] | None = None) -> bool:  # fmt: skip
        """Run ``work()`` unless ``done``; record status, seconds, the equivalent command lines and ``info``
        (what the stage was sized from, e.g. the rows an epoch covers). True when the stage is complete;
        False when another invocation is running it (the key goes to ``deferred``). A callable ``done``
        is asked again once the lock is held: the other invocation may have just finished the stage."""
        check = done if callable(done) else (lambda: bool(done))
        if check():
            self._found_done(key)
            return True
        with self.claim(key) as mine:
            if not mine:
                self.deferred.add(key)
                if key not in self._said_busy:
                    self._said_busy.add(key)
                    print(f"[busy] {key}: another invocation runs it", flush=True)
                return False
            if callable(done) and done():
                self._found_done(key)
                return True
            print(f"[run ] {key}", flush=True)
            t0 = time.perf_counter()
            cmds = [" ".join(map(str, c)) for c in cli]
            try:
                work()
            except BaseException as e:
                self.record(key, {"status": "failed", "seconds": round(time.perf_counter() - t0, 1),
                                  "error": f"{type(e).__name__}: {e}", "commands": cmds})  # fmt: skip
                raise
            seconds = time.perf_counter() - t0
            rec = {"status": "done", "seconds": round(seconds, 1), "commands": cmds, **(info or {})}
            self.record(key, rec)
            print(f"[done] {key} in {seconds:.1f} s", flush=True)
        return True

    def vb(self, *args: Any) -> list[str]:
        return ["votabench", *map(str, args)]

    # -------------------------------------------------------------------------------- stage 1
    @contextlib.contextmanager
    def shared_lock(self) -> Iterator[None]:
        """Held around the stages every seed shares (splits, the SFT collection): a second invocation on
        the same ``--out`` waits for the first to finish them, then finds them done."""
        import fcntl

        with open(self.out / ".shared.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            yield

    def splits(self) -> dict[str, list[str]]:
        path = self.out / "splits.json"
        data = _read_json(path)
        if data is None:
            from votabench.data import load_episodes

            cfg = self.p["split"]
            train = load_episodes("train")
            by_trial: dict[str, list[str]] = {}
            for e in train:
                by_trial.setdefault(e.id.split("#")[0], []).append(e.id)
            trials = sorted(by_trial)
            random.Random(cfg["seed"]).shuffle(trials)
            n_sft, n_pref, n_dev = cfg["sft_trials"], cfg["pref_trials"], cfg["dev_trials"]
            # dev comes from the end of the shuffled list: its size never moves the other slices.
            parts = {
                "sft": trials[:n_sft],
                "pref": trials[n_sft : n_sft + n_pref],
                "dev": trials[len(trials) - n_dev :],
            }
            assert n_sft + n_pref + n_dev <= len(trials), "the slices overlap"
            data = {k: [i for t in v for i in by_trial[t]] for k, v in parts.items()}
            dev_max = cfg.get("dev_episodes")
            if dev_max:
                data["dev"] = data["dev"][:dev_max]
            _write_json(path, data)
            for k, v in data.items():
                (self.out / f"{k}-episodes.txt").write_text("\n".join(v) + "\n")
        if "splits" not in self.stages:
            self.record("splits", {"status": "done", "sizes": {k: len(v) for k, v in data.items()}})
        return data

    # -------------------------------------------------------------------------------- helpers
    @staticmethod
    def collect_done(out: Path, n: int) -> bool:
        # The rows themselves are checked too: a state copied without its large files (a backup that
        # keeps only small text) must redo the stage, not fail the next one on a missing file.
        s = _read_json(out / "collect" / "summary.json")
        return bool(s) and s.get("n_episodes") == n and any(out.rglob("*.jsonl"))

    @staticmethod
    def train_done(out: Path) -> bool:
        # The run file is written when training starts ("running") and again when it stops: only a
        # finished run counts (runs of before the status field have their final votabench.json).
        run = _read_json(out / "votabench_train.json")
        if not isinstance(run, dict):
            return False
        status = run.get("status")
        finished = status == "finished" or (status is None and (out / "votabench.json").is_file())
        return finished and has_weights(out)

    @staticmethod
    def eval_done(out: Path) -> bool:
        s = _read_json(out / "summary.json")
        return bool(s) and bool(s.get("complete")) and (out / "episodes.jsonl").is_file()

    def collect(
        self, key: str, ids: list[str], out: Path, cfg: dict[str, Any], policy_args: dict[str, Any]
    ) -> bool:
        """Tree search over ``ids`` (train) into ``out``, resuming a partial collection."""
        cli = self.vb("collect", "--policy", cfg["policy"], "--judge", "oracle", "--split", "train",
                      "--out", out, "--resume", "--k", cfg["k"], "--temperature", cfg["temperature"],
                      "--max-nodes", cfg["max_nodes"], "--max-seconds", cfg["max_seconds"],
                      "--episode-batch", cfg.get("episode_batch", 1), "--seed", 0)  # fmt: skip
        if cfg.get("max_frontier"):
            cli += ["--max-frontier", str(cfg["max_frontier"])]
        cli += [x for k, v in policy_args.items() for x in ("--policy-arg", f"{k}={v}")]
        cli += [f"--episode {' --episode '.join(ids[:3])} ... ({len(ids)} ids: {self.out}/*-episodes.txt)"]

        def work() -> None:
            from votabench_treesearch.config import SearchConfig
            from votabench_treesearch.search import TreeSearchCollector

            from votabench.data import load_episodes

            search = SearchConfig(k=cfg["k"], temperature=cfg["temperature"], max_nodes=cfg["max_nodes"],
                                  max_seconds=cfg["max_seconds"], max_frontier=cfg.get("max_frontier"),
                                  seed=0, observation="text")  # fmt: skip
            col = TreeSearchCollector(cfg["policy"], "oracle", policy_args=policy_args, config=search,
                                      episode_batch=cfg.get("episode_batch", 1))  # fmt: skip
            summary = col.collect(load_episodes("train", ids=ids), out, split="train", resume=True)
            if summary["status"].get("error"):
                print(
                    f"  {summary['status']['error']} episode(s) failed: {summary['errors'][:2]}", flush=True
                )

        return self.stage(key, lambda: self.collect_done(out, len(ids)), work, [cli])

    def hf_args(self, model: Path) -> dict[str, Any]:
        ev = self.p["eval"]
        # No prompt_mode: the checkpoint's recipe (votabench.json) gives the SFT prompt it was trained on.
        args: dict[str, Any] = {"model": str(model), "max_tokens": ev["max_tokens"], "device": "cpu",
                                "dtype": "float32", "parse_retries": 0}  # fmt: skip
        if ev.get("batch_size"):
            args["batch_size"] = ev["batch_size"]
        return args

    def train(self, key: str, method: str, model: Path, data: Path, out: Path, t: dict[str, Any], seed: int,
              lam: float | None = None, state_per_batch: int | None = None,
              extra: dict[str, Any] | None = None, info: dict[str, Any] | None = None) -> bool:  # fmt: skip
        """One ``votabench train`` stage; ``extra``: more trainer options by name (``--name-with-dashes``).

        An interrupted stage continues from its newest complete checkpoint (``save_steps`` in the preset)
        when its options are the recorded ones, else starts again."""
        cli = self.vb("train", method, "--model", model, "--data", data, "--out", out,
                      "--max-steps", t["max_steps"], "--lr", t["lr"], "--batch-size", t["batch_size"],
                      "--micro-batch-size", t["micro_batch_size"], "--max-length", t["max_length"],
                      "--seed", seed, "--save-steps", t.get("save_steps", 100000), "--no-progress",
                      "--logging-steps", t.get("logging_steps", 10))  # fmt: skip
        opts: dict[str, Any] = {"max_steps": t["max_steps"], "learning_rate": t["lr"],
                                "batch_size": t["batch_size"], "micro_batch_size": t["micro_batch_size"],
                                "max_length": t["max_length"], "seed": seed,
                                "save_steps": t.get("save_steps", 100000),
                                "logging_steps": t.get("logging_steps", 10),
                                "show_progress": False}  # fmt: skip
        if method != "sft":
            cli += ["--beta", str(t["beta"])]
            opts["beta"] = t["beta"]
        if lam is not None:
            cli += ["--lambda", str(lam)]
            opts["lam"] = lam
        if state_per_batch is not None:
            cli += ["--state-per-batch", str(state_per_batch)]
            opts["state_per_batch"] = state_per_batch
        for name, value in (extra or {}).items():
            flag = "--" + name.replace("_", "-")
            cli += [flag] if value is True else [] if value is False else [flag, str(value)]
            opts[name] = value

        def work() -> None:
            from votabench_d2po.api import train
            from votabench_d2po.config import ConfigError, preset
            from votabench_d2po.rundir import last_complete

            cfg = preset(method).replace(**opts)
            res = None
            if out.exists() and last_complete(out) is not None:
                try:
                    res = train(method, model, data, out, cfg, resume=True)
                except ConfigError as e:  # the preset changed since: that stage starts again
                    print(f"  not resumed ({e}); starting again", flush=True)
            if res is None:
                if out.exists():  # an interrupted run with nothing to resume from
                    shutil.rmtree(out)
                res = train(method, model, data, out, cfg)
            if res.interrupted:
                raise KeyboardInterrupt(f"training stopped at step {res.global_step}; rerun to resume")
            for ckpt in out.glob("checkpoint-*"):  # kept for resuming only; the final model is in out
                shutil.rmtree(ckpt)
            last = {k: round(v, 4) for k, v in res.metrics.items()}
            print(f"  data: {res.report.summary()}; last: {last}",
                  flush=True)  # fmt: skip

        return self.stage(key, lambda: self.train_done(out), work, [cli], info)

    # -------------------------------------------------------------------------------- methods
    def d2po_variants(self) -> list[tuple[str, float, int | None]]:
        """(key, λ, state pairs per batch) of every D²PO model: each of ``lambdas`` with the default
        state share, then the first λ with each of ``state_per_batch`` (fewer or more state pairs)."""
        lams = list(self.p["lambdas"])
        out: list[tuple[str, float, int | None]] = [(f"d2po-l{lam:g}", lam, None) for lam in lams]
        out += [(f"d2po-l{lams[0]:g}-spb{n}", lams[0], n) for n in self.p.get("state_per_batch", [])]
        return out

    def dpo_controls(self) -> list[tuple[str, float]]:
        """(key, lr) of DPO trained with a smaller learning rate (``dpo_control_lrs``): a diagnostic,
        evaluated on every split and never a candidate of the pick. D²PO's state pairs have far
        larger gradients than its action pairs (long answers), which may fill Adam's second moment
        and shrink the action step; these runs show what a smaller step alone does to DPO."""
        return [(f"dpo-lr{lr:g}", lr) for lr in self.p.get("dpo_control_lrs", [])]

    def method_keys(self) -> list[str]:
        keys = ["S", "sft-cont", "dpo"] + [key for key, _, _ in self.d2po_variants()]
        return keys + [key for key, _ in self.dpo_controls()]

    def ckpt(self, seed: int, key: str) -> Path:
        return self.out / f"seed{seed}" / ("S" if key == "S" else key)

    def shared_stages(self) -> tuple[dict[str, list[str]], Path]:
        """The splits and the SFT data (tree search with the noisy expert), shared by the seeds."""
        sft_data = self.out / "data" / "sft"
        with self.shared_lock():
            splits = self.splits()
            self.collect("collect-sft", splits["sft"], sft_data, self.p["sft_collect"], {})
        return splits, sft_data

    def run(self) -> dict[str, Any]:
        t_all = time.perf_counter()
        splits, sft_data = self.shared_stages()
        for seed in self.seeds:
            self.per_seed_training(seed, splits, sft_data)
        for seed in self.seeds:
            self.per_seed_eval(seed, "dev")
        if not all(
            self.eval_done(self.eval_dir(s, k, "dev")) for s in self.all_seeds for k in self.method_keys()
        ):
            # Only D²PO waits for the pick; the other models' seen/unseen evals need no other seed.
            for seed in self.seeds:
                for split in self.p["eval"]["splits"]:
                    self.per_seed_eval(seed, split, keys=self.eval_keys(None))
            print("dev is not evaluated for every seed yet (another --seeds run): rerun later", flush=True)
            return {}
        d2po = self.pick_d2po()
        for seed in self.seeds:
            for split in self.p["eval"]["splits"]:
                self.per_seed_eval(seed, split, d2po)
            self.submit(seed, d2po)
        if self.seeds != self.all_seeds:
            print("done for the seeds given; rerun without --seeds to aggregate", flush=True)
            return {}
        return self.aggregate(d2po, time.perf_counter() - t_all)

    def run_s_only(self) -> dict[str, Any]:
        """The SFT model alone (presets with ``"only_s": true``): data, SFT, dev/seen/unseen eval of S.

        A probe of how far more SFT data and steps take S; the preference stages are left out.
        """
        t_all = time.perf_counter()
        splits, sft_data = self.shared_stages()
        for seed in self.seeds:
            self.per_seed_training(seed, splits, sft_data, s_only=True)
        for seed in self.seeds:
            for split in ["dev", *self.p["eval"]["splits"]]:
                self.per_seed_eval(seed, split, keys=["S"])
        rows = [self.summary_row("S", "S", seed, split)
                for split in ["dev", *self.p["eval"]["splits"]] for seed in self.seeds]  # fmt: skip
        sft = _read_json(sft_data / "collect" / "summary.json") or {}
        result = {
            "preset": self.name,
            "config": self.p,
            "rows": rows,
            "summary": summary_rows(rows),
            "data": {"sft": {k: sft.get(k) for k in ("n_episodes", "n_success", "n_sft", "wall_s")}},
            "stage_times": {k: v.get("seconds") for k, v in self.stages.items() if "seconds" in v},
            "wall_s_this_invocation": round(time.perf_counter() - t_all, 1),
        }
        _write_json(self.out / "results.json", result)
        print(f"wrote {self.out / 'results.json'}", flush=True)
        return result

    def per_seed_training(
        self, seed: int, splits: dict[str, list[str]], sft_data: Path, s_only: bool = False
    ) -> None:
        S = self.build_s(seed, sft_data)
        if s_only:
            return
        pref = self.collect_pref(seed, splits, S)
        t = self.p["pref"]
        self.train(f"s{seed}/sft-cont", "sft", S, pref, self.ckpt(seed, "sft-cont"), t, seed)
        self.train(f"s{seed}/dpo", "dpo", S, pref, self.ckpt(seed, "dpo"), t, seed)
        for key, lr in self.dpo_controls():
            self.train(f"s{seed}/{key}", "dpo", S, pref, self.ckpt(seed, key), {**t, "lr": lr}, seed)
        for key, lam, spb in self.d2po_variants():
            self.train(f"s{seed}/{key}", "d2po", S, pref, self.ckpt(seed, key), t, seed, lam=lam,
                       state_per_batch=spb)  # fmt: skip

    def build_s(self, seed: int, sft_data: Path) -> Path:
        """The seed's random init and SFT from scratch on the shared SFT data: checkpoint S."""
        init = self.out / f"seed{seed}" / "init"

        def build() -> None:
            from votabench_hf.tiny import build_tiny_text_model

            build_tiny_text_model(init, seed=seed, size=self.p["size"])

        cli = self.vb("tiny-model", "text", "--size", self.p["size"], "--seed", seed, "--out", init)
        built = (init / "votabench_tiny.json").is_file() and has_weights(init)
        self.stage(f"s{seed}/model", built, build, [cli])
        S = self.ckpt(seed, "S")
        self.train(f"s{seed}/sft", "sft", init, sft_data, S, self.p["sft"], seed)
        return S

    def collect_pref(self, seed: int, splits: dict[str, list[str]], S: Path) -> Path:
        """On-policy tree search on the preference slice (with S itself where the preset says ``hf``)."""
        pref = self.out / "data" / f"pref-seed{seed}"
        cfg = self.p["onpolicy"]
        pargs = {**self.hf_args(S), "seed": seed} if cfg["policy"] == "hf" else {"seed": seed}
        if cfg["policy"] == "hf" and cfg.get("batch_size"):
            pargs["batch_size"] = cfg["batch_size"]
        self.collect(f"s{seed}/collect-pref", splits["pref"], pref, cfg, pargs)
        return pref

    def eval_dir(self, seed: int, key: str, split: str) -> Path:
        return self.out / f"seed{seed}" / "runs" / f"{key}-{split}"

    def summary_row(self, method: str, key: str, seed: int, split: str) -> dict[str, Any]:
        """One results row (the committed ``{"method", "seed", "split", "sr", "pl", "by_type"}``)."""
        s = _read_json(self.eval_dir(seed, key, split) / "summary.json")
        by_type = {k: {"n": v["n"], "sr": v["sr"], "pl": v["pl"]} for k, v in s["by_type"].items()}
        return {"method": method, "seed": seed, "split": split, "sr": s["sr"], "pl": s["pl"],
                "n": s["n_episodes"], "by_type": by_type,
                "n_invalid_outputs": s["n_invalid_outputs"]}  # fmt: skip

    def srs(self, key: str, split: str, seeds: Sequence[int]) -> list[float]:
        return [_read_json(self.eval_dir(s, key, split) / "summary.json")["sr"] for s in seeds]

    def episode_scores(self, key: str, split: str) -> dict[str, list[tuple[float, float | None]]]:
        """``episode_id -> [(success, PL) per seed]`` of one model on one split."""
        out: dict[str, list[tuple[float, float | None]]] = {}
        for seed in self.seeds:
            for eid, sc in stats.episode_scores(self.eval_dir(seed, key, split)).items():
                out.setdefault(eid, []).append(sc)
        return out

    def eval_keys(self, d2po: str | None) -> list[str]:
        """The models evaluated on seen/unseen: D²PO only once dev has picked it."""
        return ["S", "sft-cont", "dpo", *([d2po] if d2po else []), *(k for k, _ in self.dpo_controls())]

    def per_seed_eval(
        self, seed: int, split: str, d2po: str | None = None, keys: Sequence[str] | None = None
    ) -> None:
        if keys is None:
            keys = self.method_keys() if split == "dev" else self.eval_keys(d2po)
        for key in keys:
            self.eval_one(seed, key, split)

    def eval_one(self, seed: int, key: str, split: str, goal_wording: str = "human") -> bool:
        """One ``votabench eval`` stage: model ``key`` of ``seed`` on ``split`` (``dev``: the held-out
        train slice), resuming a partial run; ``goal_wording="template"`` swaps each human goal for the
        template wording of the same goal (run directory and stage key end in ``-template``). A model
        still being trained by another invocation is left for a later pass (``deferred``)."""
        ev = self.p["eval"]
        label = split if goal_wording == "human" else f"{split}-{goal_wording}"
        if not self.train_done(self.ckpt(seed, key)):
            self.deferred.add(f"s{seed}/eval-{label}/{key}")
            return False
        out = self.eval_dir(seed, key, label)
        args = self.hf_args(self.ckpt(seed, key))
        cli = self.vb("eval", "--policy", "hf", "--observation", "text", "--lanes", ev["lanes"],
                      "--out", out, "--resume", "--no-progress", "--seed", 0,
                      "--step-timeout", 0)  # fmt: skip
        cli += [x for k, v in args.items() for x in ("--policy-arg", f"{k}={v}")]
        ids, limit = None, None
        if split == "dev":
            ids = (self.out / "dev-episodes.txt").read_text().split()
            cli += ["--split", "train", "--episodes", f"@{self.out / 'dev-episodes.txt'}"]
        else:
            limit = ev["splits"][split]
            cli += ["--split", split] + (["--limit", str(limit)] if limit else [])
        wording: dict[str, Any] = {}
        if goal_wording != "human":
            cli += ["--goal-wording", goal_wording]
            wording["goal_wording"] = goal_wording

        def work() -> None:
            from votabench.runner import RunConfig, Runner

            cfg = RunConfig(policy="hf", policy_args=args, split="train" if ids else split, episodes=ids,
                            limit=limit, lanes=ev["lanes"], seed=0, observation="text",
                            step_timeout=None, **wording)  # fmt: skip
            res = Runner(cfg, out, resume=True, progress=False).run()
            if res.interrupted:
                raise KeyboardInterrupt
            print(f"  SR {res.summary['sr']:.2f} over {res.summary['n_episodes']} episodes", flush=True)

        return self.stage(f"s{seed}/eval-{label}/{key}", lambda: self.eval_done(out), work, [cli])

    def pick_d2po(self) -> str:
        """The D²PO variant (λ, state share) with the best mean dev SR over seeds (ties: the first
        listed, λ = 1 in the presets). Only dev decides; seen/unseen are evaluated for the pick alone."""
        variants = self.d2po_variants()
        best, best_lam, best_sr = variants[0][0], variants[0][1], -1.0
        for key, lam, _ in variants:
            srs = self.srs(key, "dev", self.all_seeds)
            sr = sum(srs) / len(srs)
            if sr > best_sr + 1e-9:
                best, best_lam, best_sr = key, lam, sr
        self.record("pick-lambda", {"status": "done", "lambda": best_lam, "key": best, "dev_sr": best_sr})
        return best

    def variant(self, key: str) -> tuple[str, float, int | None]:
        return next(v for v in self.d2po_variants() if v[0] == key)

    def variant_note(self, key: str) -> str:
        _, lam, spb = self.variant(key)
        return f"lambda {lam:g}" + (f", {spb} state pairs per batch" if spb else "")

    def submit(self, seed: int, d2po: str) -> None:
        """One leaderboard submission per trained model, written and re-executed (``leaderboard verify``)."""
        subs = self.out / "submissions"
        subs.mkdir(exist_ok=True)
        for key in ["S", "sft-cont", "dpo", d2po]:
            method = "d2po" if key.startswith("d2po") else key
            name = f"method-{self.name}-{self.p['size']}-{method}-s{seed}".lower()
            path = subs / f"{name}.json"
            runs = [self.eval_dir(seed, key, split) for split in self.p["eval"]["splits"]]
            model = f"qwen2-{self.p['size']}-scratch-seed{seed}"
            base = f"votabench tiny-model text --size {self.p['size']} --seed {seed}"
            notes = f"benchmarks/method preset {self.name}" + (
                f", {self.variant_note(key)}" if method == "d2po" else ""
            )
            cli = self.vb("submit", *runs, "--name", name, "--method", f"'{METHOD_LABELS[method]}'",
                          "--model", model, "--base-model", f"'{base}'", "--notes", f"'{notes}'",
                          "--out", path, "--force")  # fmt: skip
            marker = subs / f"{name}.verified"

            def work(runs: list[Path] = runs, name: str = name, path: Path = path, model: str = model,
                     base: str = base, notes: str = notes, method: str = method,
                     marker: Path = marker, key: str = key) -> None:  # fmt: skip
                from votabench.leaderboard.checks import validate
                from votabench.leaderboard.submission import load_submission
                from votabench.leaderboard.submit import build_submission, write_submission
                from votabench.leaderboard.verify import verify

                sub = build_submission(runs, name=name, model=model, method=METHOD_LABELS[method],
                                       base_model=base, notes=notes)  # fmt: skip
                report = validate(sub, name)
                if not report.ok:
                    raise RuntimeError(f"inconsistent submission {name}: {report.errors}")
                write_submission(sub, path, force=True)
                result = verify(load_submission(path))
                if not result.ok:
                    raise RuntimeError(f"leaderboard verify failed for {path}: {result.differences[:3]}")
                marker.write_text(json.dumps({"model_key": key, **result.recomputed}) + "\n")

            # A marker of another D²PO variant (the pick moved when variants were added) is stale.
            done = (_read_json(marker) or {}).get("model_key") == key
            self.stage(f"s{seed}/submit/{method}", done, work,
                       [cli, self.vb("leaderboard", "verify", path)])  # fmt: skip

    # -------------------------------------------------------------------------------- results
    def aggregate(self, d2po: str, wall_s: float) -> dict[str, Any]:
        t0 = time.perf_counter()
        methods = {"S": "S", "sft-cont": "sft-cont", "dpo": "dpo", "d2po": d2po}
        lam = self.variant(d2po)[1]
        rows: list[dict[str, Any]] = []
        per_ep: dict[tuple[str, str], dict[str, list[tuple[float, float | None]]]] = {}
        for split in ["dev", *self.p["eval"]["splits"]]:
            for m, key in methods.items():
                rows += [self.summary_row(m, key, seed, split) for seed in self.seeds]
                per_ep[(m, split)] = self.episode_scores(key, split)
        # The D²PO variants on dev (every λ and state share, every seed): the selection's evidence.
        sweep = []
        for key, lam_i, spb in self.d2po_variants():
            srs = self.srs(key, "dev", self.seeds)
            sweep.append({"key": key, "lambda": lam_i, "state_per_batch": spb,
                          "dev_sr_mean": stats.mean_std(srs)[0], "dev_sr_seeds": srs})  # fmt: skip
        boot = self.p.get("bootstrap", {})
        # DPO's learning-rate controls on every split, and D²PO − control over episodes.
        controls = []
        for key, lr in [("dpo", self.p["pref"]["lr"]), *self.dpo_controls()]:
            c: dict[str, Any] = {"key": key, "lr": lr}
            for split in ["dev", *self.p["eval"]["splits"]]:
                srs = self.srs(key, split, self.seeds)
                mean, std = stats.mean_std(srs)
                c[split] = {"sr_mean": mean, "sr_std": std, "sr_seeds": srs}
                if split != "dev":
                    A = {e: [x[0] for x in v] for e, v in per_ep[("d2po", split)].items()}
                    B = {e: [x[0] for x in v] for e, v in self.episode_scores(key, split).items()}
                    r = stats.paired_bootstrap(A, B, boot.get("n", 2000), boot.get("seed", 0))
                    c[split]["d2po_minus"] = r
            controls.append(c)
        comparisons = []
        by_seed = {(r["method"], r["split"], r["seed"]): r for r in rows}
        pairs = (("d2po", "dpo"), ("dpo", "S"), ("d2po", "S"), ("sft-cont", "S"), ("dpo", "sft-cont"),
                 ("d2po", "sft-cont"))  # fmt: skip
        for a, b in pairs:
            for split in ["dev", *self.p["eval"]["splits"]]:
                for metric, idx in (("sr", 0), ("pl", 1)):
                    if metric == "pl" and split == "dev":
                        continue  # train episodes have no expert length L*
                    A = {e: [x[idx] for x in v] for e, v in per_ep[(a, split)].items()}
                    B = {e: [x[idx] for x in v] for e, v in per_ep[(b, split)].items()}
                    r = stats.paired_bootstrap(A, B, boot.get("n", 2000), boot.get("seed", 0))
                    # The bootstrap resamples episodes (each one's mean over seeds), so the seed-to-seed
                    # spread is not in its interval: the per-seed differences are kept beside it.
                    seed_diffs = [by_seed[(a, split, s)][metric] - by_seed[(b, split, s)][metric]
                                  for s in self.seeds]  # fmt: skip
                    comparisons.append({"a": a, "b": b, "split": split, "metric": metric, **r,
                                        "seed_diffs": seed_diffs})  # fmt: skip
        data_sizes = self.data_sizes()
        self.record("aggregate", {"status": "done", "seconds": round(time.perf_counter() - t0, 1)})
        result = {
            "preset": self.name,
            "config": self.p,
            "lambda": lam,
            "d2po_model": d2po,
            "rows": rows,
            "summary": summary_rows(rows),
            "comparisons": comparisons,
            "lambda_sweep": sweep,
            "dpo_lr_controls": controls,
            "data": data_sizes,
            "stage_times": {k: v.get("seconds") for k, v in self.stages.items() if "seconds" in v},
            "stages": self.stages,
            "wall_s_this_invocation": round(wall_s, 1),
        }
        _write_json(self.out / "results.json", result)
        (self.out / "table.md").write_text(markdown(result))
        plot(result, self.out / "plot.png")
        print(f"wrote {self.out / 'results.json'}, table.md, plot.png", flush=True)
        return result

    def data_sizes(self) -> dict[str, Any]:
        """Rows and pairs of each collection, and tokens per row (the seed-0 model's tokenizer)."""
        out: dict[str, Any] = {}
        for d in sorted((self.out / "data").iterdir()):
            s = _read_json(d / "collect" / "summary.json") or {}
            keys = ("n_episodes", "n_success", "n_sft", "n_action_pairs", "n_state_pairs", "nodes", "wall_s")
            out[d.name] = {k: s.get(k) for k in keys}
        out["tokens_per_row"] = token_counts(self.ckpt(self.seeds[0], "S"), self.out / "data")
        return out


def token_counts(model: Path, data: Path) -> dict[str, Any]:
    """Tokens per training row (prompt + answer through the chat template), by file of each collection."""
    from transformers import AutoTokenizer

    tok = AutoTokenizer.from_pretrained(model)

    def n_tokens(messages: list[dict[str, Any]]) -> int:
        msgs = [
            {"role": m["role"], "content": "".join(p.get("text", "") for p in m["content"])} for m in messages
        ]
        return len(tok(tok.apply_chat_template(msgs, tokenize=False)).input_ids)

    out: dict[str, Any] = {}
    for d in sorted(data.iterdir()):
        for name in ("sft.jsonl", "action_pairs.jsonl", "state_pairs.jsonl"):
            path = d / name
            if not path.is_file():
                continue
            counts = []
            for line in path.read_text().splitlines():
                row = json.loads(line)
                if "messages" in row:
                    counts.append(n_tokens(row["messages"]))
                else:  # a pair: prompt + the longer answer (what one sequence of the pair costs)
                    counts.append(max(n_tokens(row["prompt"] + row[k]) for k in ("chosen", "rejected")))
            if counts:
                counts.sort()
                out[f"{d.name}/{name}"] = {"rows": len(counts), "mean": round(sum(counts) / len(counts), 1),
                                           "median": counts[len(counts) // 2], "max": counts[-1]}  # fmt: skip
    return out


def summary_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean ± std over seeds per method and split, overall and per type."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["method"], r["split"]), []).append(r)
    out = []
    for (m, split), rs in groups.items():
        entry: dict[str, Any] = {"method": m, "split": split, "n_seeds": len(rs)}
        for metric in ("sr", "pl"):
            vals = [r[metric] for r in rs if r[metric] is not None]
            entry[metric] = stats.mean_std(vals) if vals else None
        entry["by_type"] = {}
        for label in rs[0]["by_type"]:
            cell = {}
            for metric in ("sr", "pl"):
                vals = [r["by_type"][label][metric] for r in rs if r["by_type"][label][metric] is not None]
                cell[metric] = stats.mean_std(vals) if vals else None
            entry["by_type"][label] = cell
        out.append(entry)
    return out


def _cell(ms: Any) -> str:
    return "–" if not ms else f"{ms[0]:.2f} ± {ms[1]:.2f}"


def markdown(result: dict[str, Any]) -> str:
    from votabench.data.models import LABEL_ORDER
    from votabench.scoring.metrics import paper_label

    d2po = result.get("d2po_model", f"d2po-l{result['lambda']:g}")
    lines = [
        f"# benchmarks/method, preset `{result['preset']}`: D²PO = `{d2po}` (λ = {result['lambda']:g})",
        "",
    ]
    order = ["S", "sft-cont", "dpo", "d2po"]
    for split in ["seen", "unseen", "dev"]:
        entries = {e["method"]: e for e in result["summary"] if e["split"] == split}
        if not entries:
            continue
        n_seeds = next(iter(entries.values()))["n_seeds"]
        lines += [f"## {split} (mean ± std over {n_seeds} seed(s))", ""]
        head = ["method"] + [
            f"{paper_label(lab)} {m}" for lab in (*LABEL_ORDER, "Overall") for m in ("SR", "PL")
        ]
        lines += ["| " + " | ".join(head) + " |", "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|"]
        for m in order:
            e = entries.get(m)
            if e is None:
                continue
            cells = []
            for lab in LABEL_ORDER:
                t = e["by_type"].get(lab) or {}
                cells += [_cell(t.get("sr")), _cell(t.get("pl"))]
            cells += [_cell(e["sr"]), _cell(e["pl"])]
            lines.append("| " + " | ".join([METHOD_LABELS[m], *cells]) + " |")
        lines.append("")
    lines += ["## Paired bootstrap over episodes (95% interval of the mean difference, points)", "",
              "| comparison | split | metric | episodes | difference | 95% interval | per seed |",
              "|:---|:---|:---|---:|---:|:---|:---|"]  # fmt: skip
    for c in result["comparisons"]:
        if c["diff"] is None:
            continue
        name = f"{METHOD_LABELS[c['a']]} − {METHOD_LABELS[c['b']]}"
        lines.append(f"| {name} | {c['split']} | {c['metric'].upper()} | {c['n_episodes']} "
                     f"| {c['diff']:+.2f} | [{c['low']:+.2f}, {c['high']:+.2f}] "
                     f"| {', '.join(f'{d:+.2f}' for d in c.get('seed_diffs', []))} |")  # fmt: skip
    lines += ["", "## D²PO variants on the held-out train slice (dev SR, mean over seeds; picks D²PO)",
              "", "| model | λ | state pairs per batch | dev SR | per seed |",
              "|:---|---:|---:|---:|:---|"]  # fmt: skip
    for s in result["lambda_sweep"]:
        per_seed = ", ".join(f"{x:.2f}" for x in s["dev_sr_seeds"])
        spb = s.get("state_per_batch") or "in proportion"
        key = s.get("key", f"d2po-l{s['lambda']:g}")
        lines.append(f"| `{key}` | {s['lambda']:g} | {spb} | {s['dev_sr_mean']:.2f} | {per_seed} |")
    if len(result.get("dpo_lr_controls", [])) > 1:
        splits = [k for k in result["dpo_lr_controls"][0] if k not in ("key", "lr")]
        lines += ["", "## DPO with a smaller learning rate (diagnostic: SR mean ± std, per seed)", "",
                  "| model | lr | " + " | ".join(splits) + " | D²PO − model (seen; unseen) |",
                  "|:---|---:|" + "---:|" * len(splits) + ":---|"]  # fmt: skip
        for c in result["dpo_lr_controls"]:
            cells = []
            for sp in splits:
                seeds = ", ".join(f"{x:.0f}" for x in c[sp]["sr_seeds"])
                cells.append(f"{c[sp]['sr_mean']:.2f} ± {c[sp]['sr_std']:.2f} ({seeds})")
            ds = [c[sp]["d2po_minus"] for sp in splits if sp != "dev"]
            diffs = "; ".join(f"{d['diff']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}]" for d in ds)
            lines.append(f"| `{c['key']}` | {c['lr']:g} | " + " | ".join(cells) + f" | {diffs} |")
    lines += ["", "## Stage times (s)", "", "| stage | seconds |", "|:---|---:|"]
    for k, v in result["stage_times"].items():
        lines.append(f"| {k} | {v} |")
    return "\n".join(lines) + "\n"


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from votabench.data.models import LABEL_ORDER
    from votabench.scoring.metrics import paper_label

    splits = [s for s in ("seen", "unseen") if any(e["split"] == s for e in result["summary"])]
    fig, axes = plt.subplots(len(splits), 2, figsize=(14, 3.6 * len(splits)), squeeze=False)
    order = ["S", "sft-cont", "dpo", "d2po"]
    groups = [*LABEL_ORDER, "Overall"]
    width = 0.8 / len(order)
    for i, split in enumerate(splits):
        entries = {e["method"]: e for e in result["summary"] if e["split"] == split}
        for j, metric in enumerate(("sr", "pl")):
            ax = axes[i][j]
            for k, m in enumerate(order):
                e = entries.get(m)
                if e is None:
                    continue
                cells = [(e["by_type"].get(g) or {}).get(metric) for g in LABEL_ORDER] + [e[metric]]
                means = [c[0] if c else 0.0 for c in cells]
                stds = [c[1] if c else 0.0 for c in cells]
                xs = [x + (k - (len(order) - 1) / 2) * width for x in range(len(groups))]
                ax.bar(xs, means, width, yerr=stds, capsize=2, label=METHOD_LABELS[m])
            ax.set_xticks(range(len(groups)), [paper_label(g) for g in groups], fontsize=8)
            ax.set_ylabel(f"{metric.upper()} (%)")
            ax.set_title(f"{split}: {metric.upper()} (mean ± std over seeds)")
            ax.set_ylim(0, 100)
        axes[i][0].legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="smoke", help="a preset of presets.json (smoke, full, ...)")
    ap.add_argument("--config", type=Path, default=HERE / "presets.json", help="presets file")
    ap.add_argument("--out", type=Path, default=None, help="output directory (default method-runs/PRESET)")
    ap.add_argument("--seeds", default=None,
                    help="comma-separated seeds of the preset, in the order to run them (e.g. one "
                         "invocation per core on one --out; round-two invocations share the stages); the "
                         "aggregate needs an invocation over all seeds")  # fmt: skip
    ap.add_argument("--publish", type=Path, default=None, metavar="DIR",
                    help="round-two presets: after the aggregate, copy results, outcomes, table and plot "
                         "into DIR (e.g. benchmarks/method/results)")  # fmt: skip
    ap.add_argument("--verdict-only", action="store_true",
                    help="round-two presets: run no stage; write the pre-registered verdict (verdict.json) "
                         "once the primary arms are evaluated for every seed")  # fmt: skip
    args = ap.parse_args(argv)
    preset = load_preset(args.preset, args.config)
    if args.seeds:
        subset = [int(x) for x in args.seeds.split(",")]
        if not set(subset) <= set(preset["seeds"]):
            ap.error(f"--seeds {args.seeds}: the preset's seeds are {preset['seeds']}")
        preset = {**preset, "seeds": subset, "all_seeds": preset["seeds"]}
    out = args.out or Path("method-runs") / args.preset
    if preset.get("round") == 2:
        sys.modules.setdefault("run_method", sys.modules[__name__])  # round2 builds on this module
        from round2 import Round2, publish, publish_verdict

        if args.verdict_only:
            Round2(preset, out.resolve(), args.preset).primary_verdict()
            if args.publish:
                publish_verdict(out.resolve(), args.publish, args.preset)
            return 0
        if Round2(preset, out.resolve(), args.preset).run() and args.publish:
            publish(out.resolve(), args.publish, args.preset)
        return 0
    if args.publish or args.verdict_only:
        ap.error("--publish and --verdict-only are for round-two presets")
    pipe = Pipeline(preset, out.resolve(), args.preset)
    pipe.run_s_only() if preset.get("only_s") else pipe.run()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
