"""Helpers of the real-model tests: a tiny GGUF writer, the first prompt of an episode, run files."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def single_thread_env() -> dict[str, str]:
    """The environment for a model subprocess: one torch thread (on a shared CPU, two threads that wait
    on each other run several times slower than one)."""
    return {**os.environ, "OMP_NUM_THREADS": "1", "NO_COLOR": "1", "COLUMNS": "200"}


def _rotary_order(w: Any, n_head: int) -> Any:
    """Rows of a query/key projection in llama.cpp's order: per head, the two rotary halves interleaved
    (transformers undoes this when it reads the file)."""
    return w.reshape(n_head, 2, w.shape[0] // n_head // 2, *w.shape[1:]).swapaxes(1, 2).reshape(w.shape)


def write_tiny_gguf(path: Path, seed: int = 0) -> tuple[Path, Any, Any]:
    """A tiny random Llama with the tiny models' tokenizer and chat template, as a float32 GGUF file.

    Returns the path, the model and the tokenizer that went in."""
    import gguf
    import torch
    from transformers import LlamaConfig, LlamaForCausalLM
    from votabench_hf.tiny import CHAT_TEMPLATE, IM_END, IM_START, PAD, SPECIAL_TOKENS, build_tokenizer

    tokenizer = build_tokenizer()
    spec = json.loads(tokenizer.backend_tokenizer.to_str())["model"]
    vocab = sorted(spec["vocab"].items(), key=lambda kv: kv[1])
    merges = [m if isinstance(m, str) else " ".join(m) for m in spec["merges"]]
    heads, kv_heads, hidden = 4, 2, 64
    config = LlamaConfig(
        vocab_size=len(vocab), hidden_size=hidden, intermediate_size=128, num_hidden_layers=2,
        num_attention_heads=heads, num_key_value_heads=kv_heads, max_position_embeddings=4096,
        rms_norm_eps=1e-6, tie_word_embeddings=False,
    )  # fmt: skip
    torch.manual_seed(seed)
    model = LlamaForCausalLM(config).eval()
    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in (PAD, IM_START, IM_END)}

    w = gguf.GGUFWriter(str(path), "llama")
    w.add_context_length(4096)
    w.add_embedding_length(hidden)
    w.add_block_count(2)
    w.add_feed_forward_length(128)
    w.add_head_count(heads)
    w.add_head_count_kv(kv_heads)
    w.add_layer_norm_rms_eps(1e-6)
    w.add_rope_freq_base(config.rope_parameters["rope_theta"])
    w.add_rope_dimension_count(hidden // heads)
    w.add_vocab_size(len(vocab))
    w.add_file_type(gguf.LlamaFileType.ALL_F32)
    w.add_tokenizer_model("gpt2")
    w.add_tokenizer_pre("default")
    w.add_token_list([t for t, _ in vocab])
    special = set(SPECIAL_TOKENS)
    w.add_token_types([gguf.TokenType.CONTROL if t in special else gguf.TokenType.NORMAL for t, _ in vocab])
    w.add_token_merges(merges)
    w.add_bos_token_id(ids[IM_START])
    w.add_eos_token_id(ids[IM_END])
    w.add_pad_token_id(ids[PAD])
    w.add_add_bos_token(False)
    w.add_chat_template(CHAT_TEMPLATE)

    sd = {k: v.detach().numpy() for k, v in model.state_dict().items()}
    names = {"self_attn.q_proj": "attn_q", "self_attn.k_proj": "attn_k", "self_attn.v_proj": "attn_v",
             "self_attn.o_proj": "attn_output", "mlp.gate_proj": "ffn_gate", "mlp.up_proj": "ffn_up",
             "mlp.down_proj": "ffn_down", "input_layernorm": "attn_norm",
             "post_attention_layernorm": "ffn_norm"}  # fmt: skip
    w.add_tensor("token_embd.weight", sd["model.embed_tokens.weight"])
    for i in range(config.num_hidden_layers):
        for hf_name, g_name in names.items():
            t = sd[f"model.layers.{i}.{hf_name}.weight"]
            if g_name in ("attn_q", "attn_k"):
                t = _rotary_order(t, heads if g_name == "attn_q" else kv_heads)
            w.add_tensor(f"blk.{i}.{g_name}.weight", t)
    w.add_tensor("output_norm.weight", sd["model.norm.weight"])
    w.add_tensor("output.weight", sd["lm_head.weight"])
    w.write_header_to_file()
    w.write_kv_data_to_file()
    w.write_tensors_to_file()
    w.close()
    return path, model, tokenizer


def first_prompt(episode_id: str, prompt_mode: str, split: str = "seen") -> str:
    """The planner prompt of an episode's first step, rebuilt from the data as the runner builds it
    (text world, seed 0, the reference rules), before any chat template."""
    from votabench.backends.symbolic import SymbolicBackend
    from votabench.data import load_episodes
    from votabench.loop.session import EpisodeSession
    from votabench.policies.base import AgentInput
    from votabench.policies.prompts import PromptBuilder

    episode = {e.id: e for e in load_episodes(split)}[episode_id]
    session = EpisodeSession(SymbolicBackend(observation="text"), episode, seed=0)
    session.reset()
    assert session.observation is not None
    inp = AgentInput(lane=0, episode=episode, observation=session.observation, history=[])
    return PromptBuilder(prompt_mode)(inp)


def sha256(text: str) -> str:
    import hashlib

    return hashlib.sha256(text.encode()).hexdigest()


def read_run(out: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    manifest = json.loads((out / "manifest.json").read_text())
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    return manifest, records
