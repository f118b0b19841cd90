"""Model sizes for training from scratch: ``votabench tiny-model text --size small|medium|large``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch", reason="the [hf] extra is not installed")
transformers = pytest.importorskip("transformers", reason="the [hf] extra is not installed")

from typer.testing import CliRunner  # noqa: E402
from votabench_hf.tiny import SIZES, _text_config_kwargs, build_tokenizer  # noqa: E402

from votabench.cli.main import app  # noqa: E402
from votabench.policies.base import HistoryItem  # noqa: E402
from votabench.policies.prompts import build_prompt  # noqa: E402


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("small") / "m"
    r = CliRunner().invoke(app, ["tiny-model", "text", "--size", "small", "--seed", "3", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


def test_small_is_a_qwen2_of_about_a_million_parameters(small: Path) -> None:
    card = json.loads((small / "votabench_tiny.json").read_text())
    assert card["size"] == "small" and card["seed"] == 3
    model = transformers.AutoModelForCausalLM.from_pretrained(small)
    assert type(model).__name__ == "Qwen2ForCausalLM"
    assert 0.5e6 < sum(p.numel() for p in model.parameters()) < 2e6
    assert model.config.hidden_size == 128 and model.config.num_hidden_layers == 4
    assert abs(float(model.model.layers[0].mlp.up_proj.weight.detach().std()) - 0.02) < 0.005  # usual init


def test_benchmark_tokenizer_makes_words_single_tokens(small: Path) -> None:
    tok = transformers.AutoTokenizer.from_pretrained(small)
    assert 1000 < len(tok) <= 3100
    for word in (" butter", " knife", " fridge", " Chill", " microwave", " held", " success"):
        assert len(tok(word, add_special_tokens=False).input_ids) == 1, word
    odd = "Ünïcödé ✓ {braces} [1] xylophonic"
    assert tok.decode(tok(odd).input_ids) == odd  # byte-level: any text encodes
    hist = [HistoryItem("find butter knife", "success "), HistoryItem("pick up butter knife", "success ")]
    seen = (
        "You are at the counter top. The counter top has an apple and a cup on it. The butter knife is held."
    )
    prompt = build_prompt(
        "sft", "Chill the slice of lettuce and put it on the dining table.", hist, [], visible=seen
    )
    row = tok.apply_chat_template(
        [
            {"role": "user", "content": prompt},
            {"role": "assistant", "content": "Action: slice\nObject: lettuce"},
        ],
        tokenize=False,
    )
    assert len(tok(row).input_ids) < 110  # about one token per word


def test_sizes_grow_and_bad_size_is_one_line(tmp_path: Path) -> None:
    tok = build_tokenizer()
    dims = [_text_config_kwargs(tok, size=s) for s in ("tiny", "small", "medium", "large")]
    n = [d["hidden_size"] * d["num_hidden_layers"] for d in dims]
    assert n == sorted(n) and set(SIZES) == {"tiny", "small", "medium", "large"}
    r = CliRunner().invoke(app, ["tiny-model", "text", "--size", "huge", "--out", str(tmp_path / "x")])
    assert r.exit_code != 0 and "use one of tiny, small, medium, large" in r.output
    assert not (tmp_path / "x").exists()
