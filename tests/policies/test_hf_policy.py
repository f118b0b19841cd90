"""The transformers policy and judge on tiny checkpoints, on CPU: batched, with images, end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch", reason="the [hf] extra is not installed")
pytest.importorskip("transformers", reason="the [hf] extra is not installed")

from PIL import Image
from typer.testing import CliRunner
from votabench_hf.engine import ModelLoadError
from votabench_hf.policy import HFPolicy

from votabench.backends.base import Observation
from votabench.data import load_episodes
from votabench.errors import VotabenchError
from votabench.policies.base import AgentInput, HistoryItem, JudgeRequest

OBJECTS = ("apple", "fridge", "microwave")


def _inputs(n: int, image: bool = True) -> list[AgentInput]:
    ep = load_episodes("seen")[0]
    out = []
    for i in range(n):
        img = Image.new("RGB", (448, 448), (40 * i, 90, 160)) if image else None
        obs = Observation(ep.instruction, "", OBJECTS, i, image=img)
        out.append(
            AgentInput(
                lane=i, episode=ep, observation=obs, history=[HistoryItem("find apple", "success ")] * i
            )
        )
    return out


def test_five_episode_eval_with_images_end_to_end_batched(
    fixed_vlm_path: Path, fixed_answer: str, tmp_path: Path
) -> None:
    from votabench.cli.main import app

    out = tmp_path / "run"
    args = ["eval", "--policy", "hf", "--model", str(fixed_vlm_path), "--split", "seen", "--limit", "5",
            "--lanes", "5", "--observation", "image", "--prompt-mode", "sft", "--max-tokens", "8",
            "--out", str(out)]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(records) == 5
    manifest = json.loads((out / "manifest.json").read_text())["config"]
    assert manifest["policy"] == "hf" and manifest["observation"] == "image"
    by_reason = {}
    for r in records:
        by_reason.setdefault(r["end_reason"], []).append(r)
        first = r["steps"][0]["policy_meta"]
        assert (
            first["batch"] == 5 and first["image"] is True
        )  # all lanes in one generate, each with its image
        assert r["steps"][0]["raw"] == fixed_answer
    # Episodes whose Object List has an apple: "find apple" 25 times, then the step limit.
    assert len(by_reason["step_limit"]) == 4
    for r in by_reason["step_limit"]:
        assert r["n_outputs"] == 25 and {s["step"] for s in r["steps"]} == {"find apple"}
        assert r["steps"][-1]["policy_meta"]["batch"] == 4
    # The living room has no apple: the answer is remapped twice (recorded), then the step is invalid.
    (bad,) = by_reason["first_step_invalid"]
    step = bad["steps"][0]
    assert step["kind"] == "invalid" and "not in the Object List" in step["policy_error"]
    assert [x["kind"] for x in step["policy_meta"]["retries"]] == ["remap", "remap"]


def test_random_vlm_answers_are_recorded_failures(tiny_vlm_path: Path) -> None:
    policy = HFPolicy(model=str(tiny_vlm_path), prompt_mode="zero-shot", max_tokens=6, parse_retries=1)
    outs = policy.act(_inputs(3))
    assert len(outs) == 3
    for o in outs:
        assert isinstance(o.raw, str) and o.step == "" and o.error
        assert o.meta["batch"] == 3 and o.meta["new_tokens"] <= 6 and len(o.meta["retries"]) == 1
    # Longer histories make longer prompts: left padding keeps every answer right after its own prompt.
    assert outs[0].meta["prompt_tokens"] < outs[2].meta["prompt_tokens"]


def test_follow_up_answers_get_their_own_token_cap(tiny_vlm_path: Path) -> None:
    """follow_up_tokens (issue 23.3) caps the remap/regen answers, not the first ones; without it a
    follow-up may be as long as a first answer (the reference protocol). The cap is in each exchange."""
    kw = {"model": str(tiny_vlm_path), "prompt_mode": "zero-shot", "max_tokens": 12, "parse_retries": 2}
    reference = HFPolicy(**kw).act(_inputs(2))
    capped = HFPolicy(**kw, follow_up_tokens=2).act(_inputs(2))
    for ref, cap in zip(reference, capped, strict=True):
        assert ref.raw == cap.raw and ref.meta["new_tokens"] == cap.meta["new_tokens"]  # first answers alike
        assert ref.meta["retries"] and cap.meta["retries"]
        assert all(x["max_new_tokens"] == 12 for x in ref.meta["retries"])
        assert all(x["max_new_tokens"] == 2 and 1 <= x["new_tokens"] <= 2 for x in cap.meta["retries"])
    assert max(x["new_tokens"] for o in reference for x in o.meta["retries"]) > 2  # the cap did bite
    with pytest.raises(ValueError, match="follow_up_tokens must be at least 1"):
        HFPolicy(**kw, follow_up_tokens=0)


def test_text_model_ignores_images_and_samples(tiny_text_path: Path) -> None:
    policy = HFPolicy(model=str(tiny_text_path), prompt_mode="sft", max_tokens=4, parse_retries=0, seed=1)
    outs = policy.act(_inputs(2))
    assert all("image" not in o.meta for o in outs)
    cands = policy.sample(_inputs(1)[0], k=3, temperature=1.0)
    assert [c.meta["sample_index"] for c in cands] == [0, 1, 2]
    assert all(isinstance(c.raw, str) for c in cands)


def test_batch_size_splits_the_generate_calls(fixed_vlm_path: Path) -> None:
    policy = HFPolicy(model=str(fixed_vlm_path), prompt_mode="sft", max_tokens=4, batch_size=2)
    outs = policy.act(_inputs(3))
    assert [o.step for o in outs] == ["find apple"] * 3


def test_clear_errors_for_bad_paths_and_options(tmp_path: Path, tiny_text_path: Path) -> None:
    with pytest.raises(ModelLoadError, match="does not exist"):
        HFPolicy(model=str(tmp_path / "nowhere"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelLoadError, match=r"no config\.json"):
        HFPolicy(model=str(tmp_path / "empty"))
    with pytest.raises(ModelLoadError, match="nor a model in the local hub cache"):
        HFPolicy(model="some-org/not-downloaded-model")
    with pytest.raises(ModelLoadError, match="needs model=PATH"):
        HFPolicy()
    with pytest.raises(ModelLoadError, match="dtype must be one of"):
        HFPolicy(model=str(tiny_text_path), dtype="float8")
    with pytest.raises(VotabenchError, match="max_tokens must be int"):
        HFPolicy(model=str(tiny_text_path), max_tokens="many")


def test_hf_judge_scores_a_batch(tmp_path: Path) -> None:
    from votabench_hf.judge import HFJudge
    from votabench_hf.tiny import build_tiny_text_model

    path = build_tiny_text_model(
        tmp_path / "judge", answer="Analysis: right order.\nGoal Progress Score: [4]"
    )
    judge = HFJudge(model=str(path), max_tokens=4)
    ep = load_episodes("seen")[0]
    reqs = [JudgeRequest(ep, [], "find apple", True, "success ", "the apple is in view")] * 2
    assert judge.score(reqs) == [4.0, 4.0]
    assert judge.last_raw[0].endswith("[4]")


@pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="limits memory with /proc and RLIMIT_AS (Linux)"
)
def test_a_model_that_does_not_fit_is_a_clear_error(tmp_path: Path) -> None:
    """A 130 MB checkpoint loaded with 60 MB of address space left: ModelLoadError with advice, no crash."""
    code = f"""
import os, resource
from transformers import Qwen2Config, Qwen2ForCausalLM
from votabench_hf.engine import LocalModel, ModelLoadError
from votabench_hf.tiny import build_tokenizer
path = {str(tmp_path / "big")!r}
cfg = Qwen2Config(vocab_size=1024, hidden_size=512, intermediate_size=2048, num_hidden_layers=8,
                  num_attention_heads=8, num_key_value_heads=8)
Qwen2ForCausalLM(cfg).save_pretrained(path)
build_tokenizer().save_pretrained(path)
vm = int(open("/proc/self/statm").read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
resource.setrlimit(resource.RLIMIT_AS, (vm + 60 * 2**20, resource.RLIM_INFINITY))
try:
    LocalModel(path, device="cpu")
    print("LOADED")
except ModelLoadError as e:
    print("ERROR", e)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "ERROR" in out.stdout, out.stdout + out.stderr[-2000:]
    assert "does not fit on cpu in float32" in out.stdout and "dtype='bfloat16'" in out.stdout


@pytest.mark.parametrize("kind", ["text", "vlm"])
def test_batching_does_not_change_greedy_answers(
    kind: str, tiny_text_path: Path, tiny_vlm_path: Path
) -> None:
    """Left padding, attention masks and (for Qwen2-VL) M-RoPE positions make a lane's answer independent of
    the other lanes in its batch."""
    path = tiny_text_path if kind == "text" else tiny_vlm_path
    policy = HFPolicy(model=str(path), prompt_mode="zero-shot", max_tokens=12, parse_retries=0)
    inputs = _inputs(3)  # histories of 0, 1 and 2 steps: three prompt lengths
    alone = [policy.act([inp])[0].raw for inp in inputs]
    together = [o.raw for o in policy.act(inputs)]
    assert together == alone


# ------------------------------------------------------------------------------ stopping at the answer
def test_answer_complete_follows_the_parser() -> None:
    from votabench_hf.stopping import answer_complete

    assert not answer_complete("Reasoning: x\nAction: find\nObject: apple")  # the object may still grow
    assert answer_complete("Reasoning: x\nAction: find\nObject: apple\n")
    assert answer_complete("Object: [apple]\nAction: open\n")  # either order: both first matches are final
    assert not answer_complete("Action: find\n")
    assert not answer_complete("Action: find\nObject:\n")  # an empty value takes the next line


def test_stopping_criteria_stop_each_sequence_on_its_own() -> None:
    """Real tokenizer output fed step by step, as generate does: each row stops when its Object line ends."""
    import torch
    from votabench_hf.stopping import answer_stopping_criteria
    from votabench_hf.tiny import build_tokenizer

    tok = build_tokenizer()
    texts = [
        "Reasoning: near.\nAction: find\nObject: apple\nReasoning: more text",
        "Action: open\nObject: fridge\n",
    ]
    prompt = tok("<|im_start|>assistant\n", add_special_tokens=False).input_ids
    rows = [tok(t, add_special_tokens=False).input_ids for t in texts]
    n = max(map(len, rows))
    rows = [r + [tok.pad_token_id] * (n - len(r)) for r in rows]
    crit = answer_stopping_criteria(tok, len(prompt))
    stopped_at: list[int | None] = [None, None]
    for t in range(1, n + 1):
        ids = torch.tensor([prompt + r[:t] for r in rows])
        done = crit(ids, None).tolist()
        for i, d in enumerate(done):
            if d and stopped_at[i] is None:
                stopped_at[i] = t
    for i, text in enumerate(texts):
        cut = tok.decode(rows[i][: stopped_at[i]], skip_special_tokens=True)
        assert cut == text[: text.index("Object:")] + text[text.index("Object:") :].split("\n")[0] + "\n"
    assert stopped_at[0] != stopped_at[1]


def test_generation_stops_at_the_end_of_the_answer(tmp_path: Path) -> None:
    """A model that would go on after its answer (end-of-turn suppressed) stops right after the Object
    line, every lane of the batch; without the criterion it runs to max_tokens."""
    from votabench_hf.engine import LocalModel
    from votabench_hf.tiny import IM_END, PAD, build_tiny_text_model

    answer = "Reasoning: the apple first.\nAction: find\nObject: apple\n"
    path = build_tiny_text_model(tmp_path / "chatty", answer=answer)
    lm = LocalModel(str(path), device="cpu")
    # Neither end-of-turn nor padding: after the answer it emits other (special) tokens until max_tokens.
    lm.model.generation_config.suppress_tokens = [
        lm.tokenizer.convert_tokens_to_ids(t) for t in (IM_END, PAD)
    ]
    prompts = [lm.render("Goal: a"), lm.render("Goal: a longer goal, so the prompts differ in length")]
    free = lm.generate(prompts, max_new_tokens=12)
    assert free.new_tokens == [[12], [12]]
    stopped = lm.generate(prompts, max_new_tokens=12, stop_at_answer=True)
    assert stopped.new_tokens == [[1], [1]] and stopped.texts == [[answer], [answer]]
    policy = HFPolicy(model=str(path), prompt_mode="sft", max_tokens=12, device="cpu")
    policy.lm.model.generation_config.suppress_tokens = lm.model.generation_config.suppress_tokens
    outs = policy.act(_inputs(2, image=False))
    assert [o.step for o in outs] == ["find apple"] * 2 and [o.meta["new_tokens"] for o in outs] == [1, 1]


# ------------------------------------------------------------------------------ no silent hub access
def _no_hub_env(endpoint: str) -> dict[str, str]:
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")}
    env["HF_ENDPOINT"] = endpoint  # a loopback server that records every request
    return env


def test_a_model_name_that_is_no_directory_fails_at_once_without_the_network(
    fake_hub, tmp_path: Path
) -> None:
    import time

    endpoint, hits = fake_hub
    cmd = [sys.executable, "-m", "votabench", "eval", "--policy", "hf", "--model", "nosuchmodel",
           "--split", "seen", "--limit", "1", "--out", str(tmp_path / "run")]  # fmt: skip
    t0 = time.monotonic()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=_no_hub_env(endpoint))
    elapsed = time.monotonic() - t0
    assert res.returncode == 2 and hits == [], res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert "'nosuchmodel' is not a checkpoint directory" in res.stderr
    assert "--allow-download" in res.stderr and elapsed < 60  # the hub retried for ~30 s before
    # Opting in asks the hub (here: a 404), and that failure is one line too.
    res = subprocess.run([*cmd, "--policy-arg", "allow_download=true"], capture_output=True, text=True,
                         timeout=120, env=_no_hub_env(endpoint))  # fmt: skip
    assert res.returncode == 2 and any("nosuchmodel" in h for h in hits)
    assert "Traceback" not in res.stderr and "cannot download 'nosuchmodel'" in res.stderr


def test_a_hub_id_in_the_local_cache_resolves_without_the_network(
    fake_hub, tiny_text_path: Path, tmp_path: Path
):
    """``org/name`` already downloaded (the hub cache's layout) loads offline, with no request."""
    import shutil

    endpoint, hits = fake_hub
    repo = tmp_path / "cache" / "models--some-org--tiny"
    commit = "0" * 40
    shutil.copytree(tiny_text_path, repo / "snapshots" / commit)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    env = {**_no_hub_env(endpoint), "HF_HUB_CACHE": str(tmp_path / "cache")}
    code = "from votabench_hf.engine import resolve_model; print(resolve_model('some-org/tiny'))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    assert Path(res.stdout.strip()) == repo / "snapshots" / commit and hits == []
