"""One spelling for an option across commands, and errors in the reader's words (issue 21.13).

``--allow-download`` is the flag in ``eval``, ``collect`` and ``train`` (``eval`` took only
``--policy-arg allow_download=true``, so docs/scale.md's cluster command failed as written); errors
raised to a caller of the Python API name its parameters (``resume=True``), not command-line flags.
"""

from __future__ import annotations

import itertools
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import typer

from votabench.cli.main import app
from votabench.runner import RunConfig, RunError, Runner
from votabench.wording import MESSAGES_ENV

REPO = Path(__file__).resolve().parents[2]
CLICK = typer.main.get_command(app)
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z-]+")


def _doc_commands(doc: str) -> list[list[str]]:
    text = (REPO / "docs" / doc).read_text()
    out = []
    for block in re.findall(r"```(?:bash|console)?\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" # ", 1)[0].strip().removeprefix("$ ")
            if not line.startswith(("votabench eval ", "votabench collect ")):
                continue
            words = shlex.split(line)
            if words[:2] in (["votabench", "eval"], ["votabench", "collect"]):
                out.append(words[1:])
    return out


def test_the_cluster_commands_of_scale_md_parse_and_opt_in_to_downloads():
    cmds = _doc_commands("scale.md")
    assert {c[0] for c in cmds} >= {"eval", "collect"}
    for words in cmds:
        CLICK.commands[words[0]].make_context(words[0], words[1:])  # every option exists, every value parses
        hub_ids = [w for flag, w in itertools.pairwise(words) if flag in ("--model", "--judge-model")]
        if any(
            re.fullmatch(r"[\w.-]+/[\w.-]+", m) and not Path(m).exists() for m in hub_ids if "runs/" not in m
        ):
            assert "--allow-download" in words, words  # a hub id loads only with the opt-in


@pytest.mark.parametrize("command", ["eval", "collect", ("train", "sft")])
def test_allow_download_is_one_flag_in_every_command(command):
    cmd = CLICK
    for part in (command,) if isinstance(command, str) else command:
        cmd = cmd.commands[part]
    param = next(p for p in cmd.params if p.name == "allow_download")
    assert param.opts == ["--allow-download"] and param.is_flag and param.default is False


def _no_hub_env(endpoint: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")}
    env["HF_ENDPOINT"] = endpoint  # a hub that answers 404 to everything
    return env


@pytest.mark.parametrize(
    "argv",
    [
        ["eval", "--policy", "hf", "--split", "seen", "--limit", "1"],
        ["collect", "--policy", "hf", "--judge", "oracle", "--split", "train", "--limit", "1"],
    ],
    ids=["eval", "collect"],
)
def test_allow_download_reaches_the_hf_policy(argv, fake_hub, tmp_path):
    pytest.importorskip("transformers", reason="the [hf] extra is not installed")
    endpoint, hits = fake_hub
    cmd = [
        sys.executable,
        "-m",
        "votabench",
        *argv,
        "--model",
        "nosuchorg/nosuchmodel",
        "--out",
        str(tmp_path / "o"),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=_no_hub_env(endpoint))
    assert res.returncode == 2 and hits == [], res.stderr
    assert (
        "pass --allow-download" in res.stderr and "allow_download=True" not in res.stderr
    )  # a flag, in a command
    res = subprocess.run(
        [*cmd, "--allow-download"], capture_output=True, text=True, timeout=180, env=_no_hub_env(endpoint)
    )
    assert res.returncode == 2 and any("nosuchmodel" in h for h in hits), res.stderr
    assert "cannot download 'nosuchorg/nosuchmodel'" in res.stderr and "Traceback" not in res.stderr


def test_python_api_errors_name_parameters_not_flags(tmp_path, monkeypatch):
    monkeypatch.delenv(MESSAGES_ENV, raising=False)
    run = tmp_path / "run"
    Runner(RunConfig(policy="expert", split="seen", limit=1), run, progress=False).run()
    messages = []
    with pytest.raises(RunError) as e:
        Runner(RunConfig(policy="expert", split="seen", limit=1), run, progress=False).run()
    messages.append(str(e.value))
    (tmp_path / "afile").write_text("x")
    with pytest.raises(RunError) as e:
        Runner(RunConfig(policy="expert", split="seen", limit=1), tmp_path / "afile", progress=False).run()
    messages.append(str(e.value))
    with pytest.raises(RunError) as e:
        RunConfig(policy="expert", rules="nosuchpreset")
    messages.append(str(e.value))
    from votabench_treesearch.search import TreeSearchCollector

    with pytest.raises(ValueError) as e:
        TreeSearchCollector(workers=2, episode_batch=4)
    messages.append(str(e.value))
    from votabench.data import load_episodes

    coll = tmp_path / "coll"
    TreeSearchCollector().collect(load_episodes("train")[:1], coll)
    with pytest.raises(Exception) as e:
        TreeSearchCollector().collect(load_episodes("train")[:1], coll)
    messages.append(str(e.value))
    from votabench.scoring import compare as cmp

    with pytest.raises(cmp.CompareError) as e:
        cmp.parse_group("nameless")
    messages.append(str(e.value))
    assert "resume=True" in messages[0] and "resume=True" in messages[4] and "workers=0" in messages[3]
    assert {m: FLAG.findall(m) for m in messages if FLAG.findall(m)} == {}


def test_python_api_hf_errors_name_parameters(tmp_path, monkeypatch):
    pytest.importorskip("transformers", reason="the [hf] extra is not installed")
    from votabench_hf.engine import ModelLoadError, resolve_model
    from votabench_hf.policy import HFPolicy

    monkeypatch.delenv(MESSAGES_ENV, raising=False)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    messages = []
    for make in (lambda: HFPolicy(), lambda: HFPolicy(model="nosuchorg/nosuchmodel"),
                 lambda: resolve_model(str(tmp_path))):  # fmt: skip
        with pytest.raises(ModelLoadError) as e:
            make()
        messages.append(str(e.value))
    assert "model=PATH" in messages[0] and "allow_download=True" in messages[1]
    assert {m: FLAG.findall(m) for m in messages if FLAG.findall(m)} == {}


def test_a_command_names_flags_and_the_api_words_come_back_after_it(tmp_path, capsys, monkeypatch):
    from votabench.cli.failures import run_app

    monkeypatch.delenv(MESSAGES_ENV, raising=False)
    run = tmp_path / "run"
    Runner(RunConfig(policy="expert", split="seen", limit=1), run, progress=False).run()
    code = run_app(app, ["eval", "--policy", "expert", "--split", "seen", "--limit", "1", "--out", str(run)])
    err = capsys.readouterr().err
    assert code == 2 and "pass --resume to continue it" in err and "choose another --out" in err
    assert MESSAGES_ENV not in os.environ  # the command's words end with it
    with pytest.raises(RunError, match="pass resume=True"):
        Runner(RunConfig(policy="expert", split="seen", limit=1), run, progress=False).run()
