"""SmolLM2-135M-Instruct, a real pretrained model, from its wheel through ``votabench eval --policy hf``.

Kept cheap (70-106 s on the 2-core machine, the one-time conversion into the test's private cache
included): one episode, zero-shot, 16 new tokens, no re-ask follow-ups. Even so it would take the suite
past its time budget, so it is marked ``real_model``: ``make test`` deselects it and ``.ci/run`` runs it
in its own step (``make test-real-model``). The costs at the reference's settings are in docs/models.md.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from real_model_helpers import first_prompt, read_run, sha256, single_thread_env

SMOLLM_SYSTEM = (
    "<|im_start|>system\nYou are a helpful AI assistant named SmolLM, trained by Hugging Face<|im_end|>\n"
)


def _gguf_chat_template(path: Path) -> str:
    """The chat template as the GGUF file itself holds it, read with the gguf package (not our converter)."""
    import gguf

    field = gguf.GGUFReader(str(path)).fields["tokenizer.chat_template"]
    return str(field.contents())


@pytest.mark.real_model
@pytest.mark.timeout(900)  # the one-time conversion alone took 140 s on 2 loaded cores
def test_smollm2_from_the_wheel_runs_an_episode_through_the_hf_policy(smollm2: Path, tmp_path: Path) -> None:
    from transformers import AutoTokenizer
    from votabench_d2po.data import Row
    from votabench_d2po.encoding import Encoder
    from votabench_hf.engine import resolve_model
    from votabench_hf.gguf_checkpoint import file_sha256
    from votabench_hf.processing import load_processor

    from votabench.runs.training_data import sft_row, user_turn

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "votabench", "eval", "--policy", "hf", "--model", str(smollm2),
           "--split", "seen", "--limit", "1", "--prompt-mode", "zero-shot", "--max-tokens", "16",
           "--policy-arg", "parse_retries=0", "--no-progress", "--out", str(out)]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=single_thread_env())
    assert res.returncode == 0, res.stderr[-3000:]
    manifest, records = read_run(out)
    assert len(records) == 1 and records[0]["error_kind"] is None, records[0].get("error")
    step = records[0]["steps"][0]
    assert isinstance(step["raw"], str) and step["raw"].strip()  # the model's own answer, recorded
    meta = step["policy_meta"]
    assert meta["new_tokens"] <= 16 and "retries" not in meta

    # The manifest names the wheel's file by its hash, and SmolLM2's own chat template.
    prov = manifest["model_provenance"]
    assert prov["gguf_sha256"] == file_sha256(smollm2) and prov["gguf_file"] == smollm2.name
    template = _gguf_chat_template(smollm2)
    assert prov["chat_template_sha256"] == sha256(template) == meta["chat_template_sha256"]

    # What the model saw: the prompt rebuilt from the data and that template (SmolLM2 writes its own
    # system message when none is sent, as the reference sends open models none).
    checkpoint = resolve_model(str(smollm2.parent))  # the folder holding the file: the same cache entry
    assert checkpoint == Path(prov["checkpoint"])
    tokenizer = AutoTokenizer.from_pretrained(checkpoint)
    text = first_prompt(records[0]["episode_id"], "zero-shot")
    seen = tokenizer.apply_chat_template([{"role": "user", "content": text}], chat_template=template,
                                         tokenize=False, add_generation_prompt=True)  # fmt: skip
    assert seen.startswith(SMOLLM_SYSTEM + "<|im_start|>user\n") and seen.endswith("<|im_start|>assistant\n")
    assert meta["prompt_sha256"] == sha256(seen)

    # The trainer's encoder renders and tokenizes the same prompt for an SFT row of that text.
    row = Row(sft_row("ep", 0, user_turn(text), "Action: find\nObject: apple"), "sft.jsonl:1", tmp_path)
    example = Encoder(load_processor(checkpoint, vision=False), False, 8192).encode_sft(row, 0)
    assert len(example.prompt_ids) == meta["prompt_tokens"]
    assert tokenizer.decode(example.prompt_ids) == seen
