"""A training run's outputs: checkpoint metadata the hf policy reads, interrupts that leave a checkpoint,
kills mid-save that never break ``--resume last``, refused overwrites and mismatched resumes, no repeated
metrics. Real tiny models, real signals."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner
from votabench_d2po.api import train
from votabench_d2po.config import ConfigError, preset

from votabench.policies.base import HistoryItem
from votabench.policies.prompts import build_prompt, builtin_template, template_hash
from votabench.policies.recipe import Recipe
from votabench.runs.training_data import DataWriter, sft_row, user_turn

FAST = dict(batch_size=2, micro_batch_size=2, warmup_ratio=0.0, show_progress=False, learning_rate=1e-3)


def _sft_data(out: Path) -> Path:
    """SFT rows whose prompts are the built-in text-world SFT prompt (the collector's default
    ``--observation text``), in a folder with no collect manifest: data from before recipes."""
    objects = ["apple", "fridge", "knife"]
    seen = "You are at the counter top. You see an apple."
    with DataWriter(out) as w:
        for i in range(4):
            history = [HistoryItem("find apple", "success ")] * i
            prompt = build_prompt("sft", "Put a chilled apple on the table.", history, objects, visible=seen)
            w.write(sft_row(f"ep{i}", i, user_turn(prompt), "Reasoning: next.\nAction: find\nObject: apple"))
    return out


def _loss_steps(out: Path) -> list[int]:
    lines = (out / "metrics.jsonl").read_text().splitlines()
    return [rec["step"] for rec in map(json.loads, lines) if "loss" in rec]


def _cli_env() -> dict[str, str]:
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root), str(root / "plugins"), env.get("PYTHONPATH", "")])
    return env


# ------------------------------------------------------------------------------ prompt mode (11.2)
def test_the_checkpoint_records_its_prompt_mode_and_eval_uses_it(tiny_text, tmp_path):
    from votabench_hf.policy import HFPolicy

    from votabench.cli.main import app
    from votabench.data import load_episodes
    from votabench.policies.recorded import apply_recorded_defaults

    ckpt = tmp_path / "sft"
    train("sft", tiny_text, _sft_data(tmp_path / "data"), ckpt, preset("sft").replace(max_steps=2, **FAST))
    for where in (ckpt, ckpt / "checkpoint-2"):
        meta = json.loads((where / "votabench.json").read_text())
        recipe = meta["recipe"]
        assert (recipe["prompt_mode"], recipe["observation"], meta["method"]) == ("sft", "text", "sft")
        assert recipe["template_sha256"] == template_hash(builtin_template("sft", "text"))

    run = tmp_path / "eval"
    args = ["eval", "--policy", "hf", "--model", str(ckpt), "--split", "seen", "--limit", "1", "--lanes", "1",
            "--max-tokens", "4", "--out", str(run)]  # fmt: skip
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "Loading weights" not in res.output
    manifest = json.loads((run / "manifest.json").read_text())["config"]
    assert manifest["policy_args"]["prompt_mode"] == "sft" and manifest["observation"] == "text"
    step = json.loads((run / "episodes.jsonl").read_text().splitlines()[0])["steps"][0]["policy_meta"]
    assert step["prompt_mode"] == "sft"
    assert step["prompt_template_sha256"] == template_hash(builtin_template("sft", "text"))  # text world

    # The prompt the policy builds is the SFT one; an explicit mode wins.
    policy = HFPolicy(model=str(ckpt), max_tokens=2, device="cpu")
    from votabench.backends.base import Observation
    from votabench.policies.base import AgentInput

    ep = load_episodes("seen")[0]
    inp = AgentInput(
        lane=0, episode=ep, observation=Observation(ep.instruction, "", ("apple",), 0), history=[]
    )
    _, _, texts = policy._render([inp])
    assert texts[0] == build_prompt("sft", ep.instruction, [], ("apple",))
    assert HFPolicy(model=str(ckpt), prompt_mode="zero-shot", max_tokens=2).prompts.mode == "zero-shot"
    # Recorded observation modes too, and explicit values win over them.
    meta["recipe"] = Recipe.builtin("sft", "none").model_dump()
    (ckpt / "votabench.json").write_text(json.dumps(meta))
    assert apply_recorded_defaults("hf", {"model": str(ckpt)}, None) == (
        {"model": str(ckpt), "prompt_mode": "sft"},
        "none",
        [],
    )
    given = apply_recorded_defaults("hf", {"model": str(ckpt), "prompt_mode": "icl"}, "image")
    assert given[:2] == ({"model": str(ckpt), "prompt_mode": "icl"}, "image") and len(given.notes) == 2
    assert apply_recorded_defaults("expert", {}, None) == ({}, "text", [])


# ------------------------------------------------------------------------------ interrupts (11.5)
def test_sigint_saves_a_checkpoint_that_resume_finishes(tiny_text, text_data, tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "votabench", "train", "sft", "--model", str(tiny_text),
           "--data", str(text_data), "--out", str(out), "--max-steps", "50", "--batch-size", "2",
           "--micro-batch-size", "2", "--lr", "1e-3", "--no-progress"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_cli_env())
    deadline = time.monotonic() + 120
    while not (out / "metrics.jsonl").exists() or len(_loss_steps(out)) < 3:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume last" in err
    ckpt = max(out.glob("checkpoint-*"), key=lambda p: int(p.name.split("-")[1]))
    step = json.loads((ckpt / "trainer_state.json").read_text())["global_step"]
    assert 3 <= step < 50 and f"interrupted at step {step} of 50: saved {ckpt}" in err
    stopped = json.loads((out / "votabench_train.json").read_text())
    assert stopped["status"] == "interrupted" and set(stopped["timings"]) == {"setup_s", "train_s"}
    # transformers' own bars (loading the model, writing the checkpoint) stay out of the command's output
    assert "Loading weights" not in err and "Writing model shards" not in err

    # What `--resume last` runs (the command itself is tested in test_cli.py), in this process.
    cfg = preset("sft").replace(
        max_steps=50, batch_size=2, micro_batch_size=2, learning_rate=1e-3, show_progress=False
    )
    done = train("sft", tiny_text, text_data, out, cfg, resume=True)
    assert not done.interrupted and done.global_step == 50
    assert _loss_steps(out) == list(range(1, 51))  # every step once, none repeated
    run = json.loads((out / "votabench_train.json").read_text())
    assert run["status"] == "finished"
    # This invocation's wall time per stage: the resumed part's training, not the first part's.
    t = run["timings"]
    assert set(t) == {"setup_s", "train_s", "save_s"} and all(v >= 0 for v in t.values())
    assert t["train_s"] > 0


def test_the_default_save_interval_follows_the_run_length(tiny_text, text_data, tmp_path):
    from transformers.utils import logging as tlog
    from votabench_d2po.trainers import default_save_steps

    assert [default_save_steps(n) for n in (1, 9, 20, 228, 10_000)] == [1, 1, 2, 23, 500]
    cfg = preset("sft").replace(max_steps=20, save_total_limit=None, **FAST)
    assert cfg.save_steps is None
    tlog.enable_progress_bar()
    train("sft", tiny_text, text_data, tmp_path / "run", cfg)
    steps = sorted(int(p.name.split("-")[1]) for p in (tmp_path / "run").glob("checkpoint-*"))
    assert steps == list(range(2, 21, 2))  # ten saves
    assert tlog.is_progress_bar_enabled()  # silenced inside the run only: library users keep their setting


# ------------------------------------------------------------------------------ outputs (16.10)
KILL_DURING_SAVE = """
import os, signal, sys, transformers
from votabench_d2po.api import train
from votabench_d2po.config import preset

original = transformers.Trainer._save_rng_state
def dying(self, output_dir):  # weights and optimizer are written, the trainer state is not yet
    if self.state.global_step == 10:
        os.kill(os.getpid(), signal.SIGKILL)
    return original(self, output_dir)
transformers.Trainer._save_rng_state = dying
cfg = preset("sft").replace(max_steps=12, save_steps=5, batch_size=2, micro_batch_size=2, warmup_ratio=0.0,
                            show_progress=False, learning_rate=1e-3)
train("sft", sys.argv[1], sys.argv[2], sys.argv[3], cfg)
"""


def test_a_kill_during_a_checkpoint_save_leaves_resume_last_working(tiny_text, text_data, tmp_path):
    out = tmp_path / "run"
    script = [
        sys.executable,
        "-c",
        textwrap.dedent(KILL_DURING_SAVE),
        str(tiny_text),
        str(text_data),
        str(out),
    ]
    res = subprocess.run(script, capture_output=True, text=True, env=_cli_env(), timeout=300)
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert sorted(p.name for p in out.glob("checkpoint-*")) == ["checkpoint-5"]  # the partial one is staged
    assert _loss_steps(out) == list(range(1, 11))
    cfg = preset("sft").replace(max_steps=12, save_steps=5, **FAST)
    resumed = train("sft", tiny_text, text_data, out, cfg, resume=True)
    first = next(h["step"] for h in resumed.log_history if "loss" in h and h["step"] > 5)
    assert first == 6 and resumed.global_step == 12  # continued from checkpoint-5, not from scratch
    assert _loss_steps(out) == list(range(1, 13))
    assert not (out / ".checkpoint-staging").exists()


def test_metrics_do_not_repeat_steps_after_a_resume(tiny_text, text_data, tmp_path):
    from transformers import TrainerCallback

    class Crash(TrainerCallback):  # the job dies at step 7, two steps after checkpoint-5
        def on_step_end(self, args, state, control, **kwargs):
            if state.global_step == 7:
                raise RuntimeError("node lost")

    out = tmp_path / "run"
    cfg = preset("sft").replace(max_steps=9, save_steps=5, **FAST)
    with pytest.raises(RuntimeError, match="node lost"):
        train("sft", tiny_text, text_data, out, cfg, callbacks=[Crash()])
    assert _loss_steps(out) == [1, 2, 3, 4, 5, 6]
    train("sft", tiny_text, text_data, out, cfg, resume=True)
    assert _loss_steps(out) == list(range(1, 10))


def test_out_at_a_finished_run_is_refused_unless_overwrite(tiny_text, text_data, tmp_path):
    out = tmp_path / "run"
    cfg = preset("sft").replace(max_steps=2, save_steps=1, save_total_limit=None, **FAST)
    train("sft", tiny_text, text_data, out, cfg)
    assert {p.name for p in out.glob("checkpoint-*")} == {"checkpoint-1", "checkpoint-2"}
    with pytest.raises(ConfigError, match="holds a finished sft run; pass overwrite=True"):
        train("sft", tiny_text, text_data, out, cfg)
    assert {p.name for p in out.glob("checkpoint-*")} == {"checkpoint-1", "checkpoint-2"}  # untouched
    train("sft", tiny_text, text_data, out, cfg.replace(max_steps=3, save_steps=3), overwrite=True)
    assert {p.name for p in out.glob("checkpoint-*")} == {"checkpoint-3"}  # the old run's are gone
    assert _loss_steps(out) == [1, 2, 3]
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        train("sft", tiny_text, text_data, tmp_path / "afile", cfg)


def test_resume_with_other_options_is_refused(tiny_text, text_data, tmp_path):
    out = tmp_path / "run"
    cfg = preset("d2po").replace(max_steps=2, save_steps=1, **FAST)
    train("d2po", tiny_text, text_data, out, cfg)
    with pytest.raises(ConfigError, match=r"learning_rate \(was 0.001, now 0.002\) differs"):
        train("d2po", tiny_text, text_data, out, cfg.replace(learning_rate=2e-3), resume=True)
    dpo = preset("dpo").replace(max_steps=2, save_steps=1, **FAST)
    with pytest.raises(ConfigError, match=r"cannot resume .*method \(was 'd2po', now 'dpo'\)"):
        train("dpo", tiny_text, text_data, out, dpo, resume=True)
    # what does not change the computation may change
    train("d2po", tiny_text, text_data, out, cfg.replace(logging_steps=2, save_steps=2), resume=True)
