"""``votabench train``: the real command group, options reaching the config, clear errors, light import."""

from __future__ import annotations

import json
import subprocess
import sys

from typer.testing import CliRunner

from votabench.cli.main import app


def test_train_d2po_command_runs_and_reports(tiny_text, text_data, tmp_path):
    out = tmp_path / "run"
    args = ["train", "d2po", "--model", str(tiny_text), "--data", str(text_data), "--out", str(out)]
    args += ["--max-steps", "2", "--batch-size", "4", "--micro-batch-size", "4", "--lr", "1e-3"]
    args += ["--lambda", "0.5", "--beta", "0.2", "--save-steps", "1", "--no-progress"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "kept 12 action, 6 state" in res.output and "saved" in res.output
    run = json.loads((out / "votabench_train.json").read_text())
    options = run["config"]["options"]
    assert options["lam"] == 0.5 and options["beta"] == 0.2 and options["max_steps"] == 2
    assert (out / "checkpoint-2").is_dir() and (out / "model.safetensors").is_file()
    # resume from the newest checkpoint: nothing left to do at max_steps 2, but it loads and finishes
    res = CliRunner().invoke(app, [*args, "--resume", "last"])
    assert res.exit_code == 0, res.output


def test_bad_options_are_clear_errors(tiny_text, text_data, tmp_path):
    base = [
        "--model",
        str(tiny_text),
        "--data",
        str(text_data),
        "--out",
        str(tmp_path / "x"),
        "--no-progress",
    ]
    res = CliRunner().invoke(app, ["train", "sft", *base, "--beta", "0.1"])
    assert res.exit_code != 0 and "dpo/d2po only" in res.output
    res = CliRunner().invoke(app, ["train", "dpo", *base, "--lambda", "1"])
    assert res.exit_code != 0 and "action pairs only" in res.output
    res = CliRunner().invoke(app, ["train", "d2po", *base, "--batch-size", "6", "--micro-batch-size", "4"])
    assert res.exit_code != 0 and "not a multiple" in str(res.exception)
    res = CliRunner().invoke(app, ["train", "d2po", *base[:2], "--data", str(tmp_path / "nope"), *base[4:]])
    assert res.exit_code != 0 and "data path not found" in str(res.exception)


def test_the_command_module_imports_no_torch():
    code = "import sys, votabench_d2po.cli, votabench.runs.training_data; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_shipped_accelerate_configs_load():
    from accelerate.commands.config.config_args import load_config_from_file
    from votabench_d2po import ACCELERATE_CONFIGS, accelerate_config

    kinds = {}
    for name in ACCELERATE_CONFIGS:
        cfg = load_config_from_file(accelerate_config(name))
        kinds[name] = (cfg.distributed_type.value, (cfg.deepspeed_config or {}).get("zero_stage"))
    assert kinds == {
        "ddp": ("MULTI_GPU", None),
        "zero2": ("DEEPSPEED", 2),
        "zero3": ("DEEPSPEED", 3),
        "fsdp": ("FSDP", None),
    }


def test_a_model_name_that_is_no_directory_fails_at_once_without_the_network(fake_hub, text_data, tmp_path):
    import os
    import time

    endpoint, hits = fake_hub
    env = {k: v for k, v in os.environ.items() if k not in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")}
    env["HF_ENDPOINT"] = endpoint  # as a user's machine: downloads not switched off, a hub that answers
    cmd = [sys.executable, "-m", "votabench", "train", "d2po", "--model", "nosuchmodel",
           "--data", str(text_data), "--out", str(tmp_path / "out")]  # fmt: skip
    t0 = time.monotonic()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 2 and hits == [] and time.monotonic() - t0 < 60, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert "'nosuchmodel' is not a checkpoint directory" in res.stderr and "--allow-download" in res.stderr
    assert not (tmp_path / "out").exists()
    res = subprocess.run([*cmd, "--allow-download"], capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 2 and any("nosuchmodel" in h for h in hits)
    assert "Traceback" not in res.stderr and "cannot download 'nosuchmodel'" in res.stderr
