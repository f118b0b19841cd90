"""The recipe travels with the data: ``collect`` records how its prompts are made, ``train`` copies that
into every checkpoint, ``eval --policy hf`` uses it. The README's CPU chain on text-world and on
image-world rows, and the one reader's migration of data and checkpoints from before recipes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner
from votabench_d2po.config import ConfigError
from votabench_d2po.meta import builtin_template_of, data_recipe, resolve_recipe

from votabench.policies.base import HistoryItem
from votabench.policies.parsing import parse_response
from votabench.policies.prompts import build_prompt
from votabench.policies.recipe import Recipe, RecipeError, read_checkpoint_recipe
from votabench.policies.recorded import apply_recorded_defaults, run_recipe
from votabench.runs.training_data import DataWriter, message_text, sft_row, state_pair, user_turn

SEEN = "You are at the counter top. You see an apple and a fridge."
OBJECTS = ["apple", "fridge", "knife"]


def _invoke(*args: Any) -> str:
    from votabench.cli.main import app

    res = CliRunner().invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res.output


def _jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


# ------------------------------------------------------------------------------ the README chain
@pytest.fixture
def one_thread():
    """One torch thread: a 0.14 M-parameter model trains about 10x faster so than with two threads on a
    busy 2-core machine."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("observation", ["text", "image"])
def test_the_readme_chain_evaluates_a_checkpoint_with_the_prompt_it_learned(
    observation, tmp_path, one_thread
):
    """tiny model -> collect -> train sft -> eval hf, with no --prompt-mode (nor --observation at eval)."""
    image = observation == "image"
    base, data, ckpt, run = (tmp_path / name for name in ("base", "data", "sft", "eval"))
    _invoke("tiny-model", "vlm" if image else "text", "--out", base)
    _invoke("collect", "--policy", "noisy-expert", "--judge", "oracle", "--split", "train", "--limit", 40,
            "--out", data, *(["--observation", "image"] if image else []))  # fmt: skip
    _invoke("train", "sft", "--model", base, "--data", data, "--out", ckpt, "--max-steps", 30,
            "--batch-size", 8, "--micro-batch-size", 8, "--lr", "1e-2", "--save-steps", 15,
            "--no-progress")  # fmt: skip
    _invoke("eval", "--policy", "hf", "--model", ckpt, "--split", "seen", "--limit", 4, "--lanes", 4,
            "--max-tokens", 64, "--out", run, "--no-progress")  # fmt: skip

    recipe = Recipe.builtin("sft", observation)
    assert recipe.template == ("sft" if image else "sft-text")
    collected = json.loads((data / "collect" / "manifest.json").read_text())["recipe"]
    for where in (ckpt, ckpt / "checkpoint-15", ckpt / "checkpoint-30"):
        assert json.loads((where / "votabench.json").read_text())["recipe"] == collected
        assert read_checkpoint_recipe(where) == recipe
    manifest = json.loads((run / "manifest.json").read_text())
    config = manifest["config"]  # the run's settings (the recipe is beside them)
    assert config["policy_args"]["prompt_mode"] == "sft" and config["observation"] == observation
    assert Recipe.model_validate(manifest["recipe"]) == recipe
    steps = [s for ep in _jsonl(run / "episodes.jsonl") for s in ep["steps"]]
    assert {s["policy_meta"]["prompt_template_sha256"] for s in steps} == {recipe.template_sha256}
    assert all(s["policy_meta"].get("image") is (True if image else None) for s in steps)
    raws = [s["raw"] for s in steps]
    if image:
        # The image-world answer is about 38 tokens with its reasoning line: 30 steps teach the tiny VLM
        # how it starts, not all of it (even 90 steps leave half the answers without an Object line).
        assert all(raw.startswith("Reasoning: ") for raw in raws), raws
        return
    # The text-world answer (Action and Object lines) is learned: the first answers have both fields
    # (what they name may be missing from the scene: the follow-ups then fail), and some are valid steps.
    answered = [raw for raw in raws if (p := parse_response(raw, [])).action and p.object]
    assert len(answered) >= 0.8 * len(raws), raws
    assert any(s["step"] and s["kind"] != "invalid" for s in steps)


# ------------------------------------------------------------------------------ collect
@pytest.mark.parametrize(("observation", "world"), [("text", "text"), ("both", "text"), ("image", "image")])
def test_the_collector_records_the_recipe_its_rows_are_made_with(observation, world, tmp_path):
    from votabench_treesearch.search import TreeSearchCollector

    from votabench.data import load_episodes

    col = TreeSearchCollector("noisy-expert", "oracle", config={"observation": observation})
    col.collect(load_episodes("train")[:3], tmp_path / "d")
    recorded = json.loads((tmp_path / "d" / "collect" / "manifest.json").read_text())["recipe"]
    assert Recipe.model_validate(recorded) == Recipe.builtin("sft", observation)
    assert recorded["template_world"] == world
    rows = _jsonl(tmp_path / "d" / "sft.jsonl")
    assert rows and {builtin_template_of(message_text(r["messages"][:-1])) for r in rows} == {("sft", world)}
    assert data_recipe(rows, tmp_path / "d") == Recipe.builtin("sft", observation)


# ------------------------------------------------------------------------------ data
def _rows(out: Path, world: str, images: bool = False, n: int = 3) -> Path:
    """SFT rows filled from the built-in sft template of ``world``, with no collect manifest."""
    from PIL import Image

    with DataWriter(out) as w:
        for i in range(n):
            history = [HistoryItem("find apple", "success ")] * i
            visible = SEEN if world == "text" else None
            prompt = build_prompt(
                "sft", "Put a chilled apple on the table.", history, OBJECTS, visible=visible
            )
            imgs = [w.save_image(Image.new("RGB", (28, 28)), f"s{i}.png")] if images else []
            w.write(
                sft_row(f"ep{i}", i, user_turn(prompt, len(imgs)), "Action: find\nObject: apple", images=imgs)
            )
    return out


def _manifest(data: Path, **fields: Any) -> None:
    (data / "collect").mkdir(parents=True, exist_ok=True)
    (data / "collect" / "manifest.json").write_text(json.dumps(fields))


def test_new_data_is_read_from_its_manifest_never_from_its_rows(tmp_path):
    data = _rows(tmp_path / "d", "image")  # rows of the image-world template ...
    _manifest(data, recipe=Recipe.builtin("sft", "text").model_dump(), config={"observation": "text"})
    rows = _jsonl(data / "sft.jsonl")
    assert data_recipe(rows, data) == Recipe.builtin("sft", "text")  # ... the recorded recipe decides
    assert data_recipe(rows, data / "sft.jsonl") == Recipe.builtin("sft", "text")  # a data file: its folder
    (data / "collect" / "manifest.json").write_text('{"recipe": {"prompt_mode": "sft"}}')
    with pytest.raises(RecipeError, match=r"manifest.json: a malformed recipe \(observation: Field required"):
        data_recipe(rows, data)
    (data / "collect" / "manifest.json").write_text("{not json")
    with pytest.raises(RecipeError, match="is not valid JSON"):
        data_recipe(rows, data)


def test_data_from_before_recipes_is_migrated_from_either_worlds_template(tmp_path):
    text = _rows(tmp_path / "text", "text")
    assert data_recipe(_jsonl(text / "sft.jsonl"), text) == Recipe.builtin("sft", "text")  # defect 1
    image = _rows(tmp_path / "image", "image", images=True)
    assert data_recipe(_jsonl(image / "sft.jsonl"), image) == Recipe.builtin("sft", "image")
    bare = _rows(tmp_path / "bare", "image")  # the image wording without images: --observation none
    assert data_recipe(_jsonl(bare / "sft.jsonl"), bare) == Recipe.builtin("sft", "none")
    both = _rows(tmp_path / "both", "text", images=True)
    assert data_recipe(_jsonl(both / "sft.jsonl"), both) == Recipe.builtin("sft", "both")
    _manifest(text, config={"observation": "both"})  # an old collector's manifest: its observation mode
    assert data_recipe(_jsonl(text / "sft.jsonl"), text) == Recipe.builtin("sft", "both")

    own = tmp_path / "own"
    with DataWriter(own) as w:
        w.write(
            sft_row(
                "e", 0, user_turn("Plan the next step for: cool an apple."), "Action: find\nObject: apple"
            )
        )
    assert data_recipe(_jsonl(own / "sft.jsonl"), own) == Recipe.unknown_prompts("text")
    states = tmp_path / "states"
    with DataWriter(states) as w:
        w.write(state_pair("e", 0, user_turn("Step: open fridge."), "Next State: open", "Next State: shut"))
    assert data_recipe(_jsonl(states / "state_pairs.jsonl"), states) is None  # no planner prompt at all


# ------------------------------------------------------------------------------ checkpoints
def _checkpoint(path: Path, info: Any) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    (path / "votabench.json").write_text(info if isinstance(info, str) else json.dumps(info))
    return path


def test_the_one_reader_of_a_checkpoints_recipe_and_its_migration(tmp_path):
    sft_text = Recipe.builtin("sft", "text")
    new = _checkpoint(tmp_path / "new", {"schema": "votabench.checkpoint/2", "recipe": sft_text.model_dump()})
    assert read_checkpoint_recipe(new) == sft_text
    assert read_checkpoint_recipe(tmp_path) is None  # no votabench.json: a model of no recipe
    assert read_checkpoint_recipe(_checkpoint(tmp_path / "none", {"recipe": None})) is None
    # Checkpoints of votabench.checkpoint/1 recorded the prompt and observation modes at the top.
    old = _checkpoint(tmp_path / "old", {"schema": "votabench.checkpoint/1", "prompt_mode": "sft"})
    assert read_checkpoint_recipe(old) == sft_text
    old_image = _checkpoint(tmp_path / "old-image", {"prompt_mode": "sft", "observation": "image"})
    assert read_checkpoint_recipe(old_image) == Recipe.builtin("sft", "image")
    old_obs = _checkpoint(tmp_path / "old-obs", {"observation": "image", "method": "dpo"})
    assert read_checkpoint_recipe(old_obs) == Recipe.unknown_prompts("image")
    assert read_checkpoint_recipe(_checkpoint(tmp_path / "old-none", {"method": "sft"})) is None

    bad = {
        "{oops": "is not valid JSON",
        "[1]": "holds list, not a JSON object",
        json.dumps({"recipe": {**sft_text.model_dump(), "version": 2}}): "version 2 was written by a newer",
        json.dumps({"recipe": {**sft_text.model_dump(), "prompt_mode": "two-shot"}}): "malformed recipe",
        json.dumps({"recipe": {**sft_text.model_dump(), "template_sha256": None}}): "given together",
        json.dumps({"prompt_mode": "two-shot"}): "unknown prompt mode 'two-shot'",
        json.dumps({"prompt_mode": "sft", "observation": "video"}): "observation 'video' is not one of",
    }
    for i, (text, message) in enumerate(bad.items()):
        with pytest.raises(RecipeError, match=message):
            read_checkpoint_recipe(_checkpoint(tmp_path / f"bad{i}", text))


def test_a_run_from_a_checkpoint_keeps_its_recipe_or_refuses_a_contradiction(tmp_path):
    sft_text = Recipe.builtin("sft", "text")
    base = _checkpoint(tmp_path / "sft", {"recipe": sft_text.model_dump()})
    assert resolve_recipe(None, "data", base) == sft_text  # pairs that record nothing: the base's
    assert resolve_recipe(Recipe.unknown_prompts("text"), "data", base) == sft_text
    assert resolve_recipe(sft_text, "data", tmp_path / "hub-model") == sft_text  # a base of no recipe
    with pytest.raises(
        ConfigError, match=r"the data's observation differ from the base model's: data records"
    ):
        resolve_recipe(Recipe.builtin("sft", "both"), "data", base)
    with pytest.raises(ConfigError, match=r"prompt and observation differ .* trained with prompt mode sft"):
        resolve_recipe(Recipe.builtin("icl", "image"), "data", base)


def test_a_d2po_run_on_pairs_of_no_recipe_inherits_the_sft_checkpoints(
    tiny_text, text_data, tmp_path, one_thread
):
    from votabench_d2po.api import train
    from votabench_d2po.config import preset

    fast = dict(batch_size=2, micro_batch_size=2, warmup_ratio=0.0, show_progress=False, learning_rate=1e-3)
    sft = tmp_path / "sft"
    train(
        "sft",
        tiny_text,
        _rows(tmp_path / "rows", "text", n=4),
        sft,
        preset("sft").replace(max_steps=1, **fast),
    )
    d2po = tmp_path / "d2po"
    train("d2po", sft, text_data, d2po, preset("d2po").replace(max_steps=2, save_steps=1, **fast))
    for where in (d2po, d2po / "checkpoint-1", d2po / "checkpoint-2"):
        assert read_checkpoint_recipe(where) == Recipe.builtin("sft", "text")
    assert json.loads((d2po / "votabench_train.json").read_text())["recipe"]["template"] == "sft-text"
    # Data collected in the image world, on top of the text-world SFT model: refused before any step.
    image = _rows(tmp_path / "image", "image")
    _manifest(image, recipe=Recipe.builtin("sft", "image").model_dump())
    with pytest.raises(ConfigError, match=r"the data's prompt and observation differ from the base model's"):
        train("sft", sft, image, tmp_path / "more", preset("sft").replace(max_steps=1, **fast))
    assert not (tmp_path / "more" / "votabench.json").exists()


# ------------------------------------------------------------------------------ eval
def test_eval_fills_in_the_recipe_and_says_when_explicit_options_differ(tmp_path):
    ckpt = str(_checkpoint(tmp_path / "ckpt", {"recipe": Recipe.builtin("sft", "image").model_dump()}))
    assert apply_recorded_defaults("hf", {"model": ckpt}, None) == (
        {"model": ckpt, "prompt_mode": "sft"},
        "image",
        [],
    )
    options, observation, notes = apply_recorded_defaults("hf", {"model": ckpt, "prompt_mode": "icl"}, "text")
    assert (options["prompt_mode"], observation) == ("icl", "text")
    assert len(notes) == 2 and "trained with prompt mode sft (template sft " in notes[0]
    assert "--prompt-mode icl as asked" in notes[0] and "--observation text as asked" in notes[1]
    assert apply_recorded_defaults("expert", {}, None) == ({}, "text", [])
    # The run's manifest records the recipe it runs with: explicit options over the recorded one.
    assert run_recipe("hf", {"model": ckpt}, "image") == Recipe.builtin("sft", "image")
    assert run_recipe("hf", {"model": ckpt, "prompt_mode": "zero-shot"}, "both") == Recipe.builtin(
        "zero-shot", "both"
    )
    template = tmp_path / "mine.txt"
    template.write_text("{goal} | {object_names}\nAction:\nObject:")
    custom = run_recipe("openai", {"prompt_mode": "sft", "template": str(template)}, "text")
    assert custom is not None and (custom.template, custom.template_path) == ("custom", str(template))
    assert custom.template_world is None and custom.template_sha256 is not None
    assert run_recipe("expert", {}, "text") is None and run_recipe("openai", {}, "text") is None
    assert (
        run_recipe("openai", {"prompt_mode": "sft", "template": str(tmp_path / "missing.txt")}, "text")
        is None
    )
