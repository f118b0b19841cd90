"""The model's own chat template, a system prompt where it renders one, and records that say what was sent."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from real_model_helpers import first_prompt, read_run, sha256
from typer.testing import CliRunner

# A template that refuses the system role (Gemma's way) and one that silently skips it.
REFUSES_SYSTEM = (
    "{%- for message in messages -%}"
    "{%- if message['role'] == 'system' -%}{{ raise_exception('System role not supported') }}{%- endif -%}"
    "{{- '<|im_start|>' + message['role'] + '\\n' + message['content'] + '<|im_end|>\\n' -}}"
    "{%- endfor -%}{%- if add_generation_prompt -%}{{- '<|im_start|>assistant\\n' -}}{%- endif -%}"
)
DROPS_SYSTEM = (
    "{%- for message in messages if message['role'] != 'system' -%}"
    "{{- '<|im_start|>' + message['role'] + '\\n' + message['content'] + '<|im_end|>\\n' -}}"
    "{%- endfor -%}{%- if add_generation_prompt -%}{{- '<|im_start|>assistant\\n' -}}{%- endif -%}"
)


@pytest.fixture(scope="module")
def tiny_text(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from votabench_hf.tiny import build_tiny_text_model

    return build_tiny_text_model(tmp_path_factory.mktemp("tiny-text"))


def test_the_prompt_the_model_sees_is_the_one_the_records_say(tiny_text: Path, tmp_path: Path) -> None:
    """Rebuilt from the data, the manifest's chat template and the recorded system prompt, the first
    prompt hashes to the step's recorded ``prompt_sha256`` and has its recorded token count."""
    from transformers import AutoTokenizer
    from votabench_hf.engine import chat_template_text

    from votabench.cli.main import app

    out = tmp_path / "run"
    args = ["eval", "--policy", "hf", "--model", str(tiny_text), "--split", "seen", "--limit", "1",
            "--prompt-mode", "zero-shot", "--max-tokens", "4", "--policy-arg", "parse_retries=0",
            "--policy-arg", "system_prompt=You plan household tasks.", "--no-progress",
            "--out", str(out)]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    manifest, records = read_run(out)
    template = chat_template_text(tiny_text)
    assert template is not None and manifest["model_provenance"]["chat_template_sha256"] == sha256(template)
    step = records[0]["steps"][0]["policy_meta"]
    assert step["chat_template_sha256"] == sha256(template) and "system_dropped" not in step

    tokenizer = AutoTokenizer.from_pretrained(tiny_text)
    text = first_prompt(records[0]["episode_id"], manifest["config"]["policy_args"]["prompt_mode"])
    messages = [{"role": "system", "content": manifest["config"]["policy_args"]["system_prompt"]},
                {"role": "user", "content": text}]  # fmt: skip
    seen = tokenizer.apply_chat_template(
        messages, chat_template=template, tokenize=False, add_generation_prompt=True
    )
    assert seen.startswith("<|im_start|>system\nYou plan household tasks.<|im_end|>\n<|im_start|>user\n")
    assert step["prompt_sha256"] == sha256(seen)
    assert step["prompt_tokens"] == len(tokenizer(seen, add_special_tokens=False).input_ids)


@pytest.mark.parametrize("template", [REFUSES_SYSTEM, DROPS_SYSTEM], ids=["refuses", "drops"])
def test_a_template_without_a_system_role_gets_the_conversation_without_it(
    tiny_text: Path, tmp_path: Path, template: str
) -> None:
    """As behind a chat server: the model sees what its template renders; the step records the loss."""
    from votabench_hf.policy import HFPolicy

    from votabench.backends.symbolic import SymbolicBackend
    from votabench.data import load_episodes
    from votabench.policies.base import AgentInput

    model = tmp_path / "model"
    shutil.copytree(tiny_text, model)
    (model / "chat_template.jinja").write_text(template)
    policy = HFPolicy(
        model=str(model), prompt_mode="sft", max_tokens=4, parse_retries=1, system_prompt="Be brief."
    )
    assert not policy.lm.system_supported
    rendered = policy.lm.render("hi", system="Be brief.")
    assert rendered == "<|im_start|>user\nhi<|im_end|>\n<|im_start|>assistant\n"
    episode = load_episodes("seen")[0]
    obs = SymbolicBackend(observation="text").reset(episode, 0)
    out = policy.act([AgentInput(lane=0, episode=episode, observation=obs, history=[])])[0]
    assert out.meta["system_dropped"] is True and out.meta["chat_template_sha256"] == sha256(template)
