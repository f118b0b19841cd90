"""A GGUF file as ``--model``: converted once, faithfully, to a cached checkpoint every consumer loads."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from real_model_helpers import read_run, sha256, write_tiny_gguf
from typer.testing import CliRunner
from votabench_hf.engine import ModelLoadError, resolve_model
from votabench_hf.gguf_checkpoint import CARD, cache_root

TinyGGUF = tuple[Path, Any, Any]


def _file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_gguf_file_converts_once_to_the_weights_tokenizer_and_template_that_went_in(
    tiny_gguf: TinyGGUF,
) -> None:
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer
    from votabench_hf.engine import chat_template_text
    from votabench_hf.tiny import CHAT_TEMPLATE

    gguf, model, tokenizer = tiny_gguf
    folder = resolve_model(str(gguf))
    sha = _file_sha(gguf)
    assert folder == cache_root() / sha and str(folder).startswith(os.environ["VOTABENCH_HOME"])
    card = json.loads((folder / CARD).read_text())
    assert card["gguf_sha256"] == sha and card["architecture"] == "LlamaForCausalLM"

    plain = AutoModelForCausalLM.from_pretrained(folder)  # a plain checkpoint: no gguf_file needed
    want, got = model.state_dict(), plain.state_dict()
    assert set(want) == set(got)
    assert all(torch.equal(want[k], got[k]) for k in want)  # query/key rows back in transformers' order
    text = "Action: pick up\nObject: apple counter top <|im_end|>"
    assert AutoTokenizer.from_pretrained(folder)(text).input_ids == tokenizer(text).input_ids
    assert chat_template_text(folder) == CHAT_TEMPLATE

    # Converted once: the next uses (the file, or the folder holding it) load the cached folder as is.
    stamp = (folder / CARD).stat().st_mtime_ns
    assert resolve_model(str(gguf)) == folder == resolve_model(str(gguf.parent))
    assert (folder / CARD).stat().st_mtime_ns == stamp


def test_concurrent_first_uses_convert_once(tiny_gguf: TinyGGUF, tmp_path: Path) -> None:
    """Two processes that both find the file unconverted: one converts, the other waits and reuses it."""
    gguf = tiny_gguf[0]
    env = {**os.environ, "VOTABENCH_HOME": str(tmp_path / "home"), "OMP_NUM_THREADS": "1"}
    code = f"from votabench_hf.engine import resolve_model; print(resolve_model({str(gguf)!r}))"
    cmd = [sys.executable, "-c", code]
    procs = [
        subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=240) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in outs]
    paths = {Path(out.strip()) for out, _ in outs}
    root = tmp_path / "home" / "models" / "gguf"
    assert paths == {root / _file_sha(gguf)}
    assert sum(err.count("converting ") for _, err in outs) == 1
    leftovers = [p.name for p in root.iterdir() if p.is_dir() and p.name.startswith(".")]
    assert leftovers == []  # the working folder became the checkpoint by one rename


def test_bad_gguf_arguments_are_clear_errors(tiny_gguf: TinyGGUF, tmp_path: Path) -> None:
    two = tmp_path / "two"
    two.mkdir()
    for name in ("a.gguf", "b.gguf"):
        shutil.copy(tiny_gguf[0], two / name)
    with pytest.raises(ModelLoadError, match=r"holds 2 GGUF files \(a\.gguf, b\.gguf\); give --model the"):
        resolve_model(str(two))

    broken = tmp_path / "broken.gguf"
    broken.write_bytes(b"not a gguf file at all" * 100)
    with pytest.raises(ModelLoadError, match=r"cannot load broken\.gguf with transformers' GGUF reader"):
        resolve_model(str(broken))
    assert not (cache_root() / _file_sha(broken)).exists()  # nothing half-made is left for the next use

    other = tmp_path / "weights.bin"
    other.write_bytes(b"x")
    with pytest.raises(ModelLoadError, match=r"is a file; model must be a checkpoint directory or a "):
        resolve_model(str(other))


def test_eval_records_the_file_and_template_hashes_and_refuses_a_changed_file(
    tiny_gguf: TinyGGUF, tmp_path: Path
) -> None:
    from votabench_hf.tiny import CHAT_TEMPLATE

    from votabench.cli.main import app

    gguf = tmp_path / "model.gguf"
    shutil.copy(tiny_gguf[0], gguf)
    out = tmp_path / "run"
    args = ["eval", "--policy", "hf", "--model", str(gguf), "--split", "seen", "--limit", "1",
            "--max-tokens", "4", "--policy-arg", "parse_retries=0", "--no-progress",
            "--out", str(out)]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    manifest, records = read_run(out)
    prov = manifest["model_provenance"]
    assert prov["gguf_sha256"] == _file_sha(gguf) and prov["gguf_file"] == "model.gguf"
    assert prov["chat_template_sha256"] == sha256(CHAT_TEMPLATE)
    assert Path(prov["checkpoint"]) == cache_root() / _file_sha(gguf)
    assert manifest["config"]["policy_args"]["model"] == str(gguf)  # what the user gave, as given
    meta = records[0]["steps"][0]["policy_meta"]
    assert meta["chat_template_sha256"] == prov["chat_template_sha256"]

    write_tiny_gguf(gguf, seed=1)  # other weights under the same name
    result = CliRunner().invoke(app, [*args, "--resume"])
    assert result.exit_code != 0
    assert "the model (its weights' file or chat template) differs" in str(result.exception)


def test_the_judge_and_the_trainer_take_a_gguf_file(tiny_gguf: TinyGGUF, tmp_path: Path) -> None:
    from votabench_hf.judge import HFJudge
    from votabench_treesearch.search import TreeSearchCollector

    from votabench.cli.main import app
    from votabench.runs.training_data import DataWriter, sft_row, user_turn

    gguf = tiny_gguf[0]
    sha = _file_sha(gguf)
    folder = cache_root() / sha
    assert HFJudge(model=str(gguf)).lm.source == folder
    # A collection's manifest records its policy's and judge's models (what collect/manifest.json holds).
    collector = TreeSearchCollector(
        "hf", "hf", policy_args={"model": str(gguf)}, judge_args={"model": str(gguf.parent)}
    )
    extra = collector.manifest("train").model_extra or {}
    for key in ("model_provenance", "judge_model_provenance"):
        assert extra[key]["gguf_sha256"] == sha and Path(extra[key]["checkpoint"]) == folder
    assert "judge_model_provenance" not in (TreeSearchCollector().manifest("train").model_extra or {})

    data = tmp_path / "data"
    with DataWriter(data) as w:
        for i in range(4):
            prompt = user_turn(f"Goal: put apple {i} in the fridge.")
            w.write(sft_row(f"ep{i}", 0, prompt, "Action: find\nObject: apple"))
    out = tmp_path / "sft"
    args = ["train", "sft", "--model", str(gguf), "--data", str(data), "--out", str(out), "--max-steps", "1",
            "--batch-size", "2", "--micro-batch-size", "2", "--no-progress"]  # fmt: skip
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    run = json.loads((out / "votabench_train.json").read_text())
    assert run["config"]["base_model"] == str(folder.resolve())  # the converted folder, named by the hash
    prov = run["model_provenance"]
    assert prov["gguf_sha256"] == sha and prov["gguf_file"] == gguf.name
    assert Path(prov["checkpoint"]) == folder
    assert (out / "model.safetensors").is_file() and (out / "chat_template.jinja").is_file()
