"""Help and flags: every option explained, no ``--no-no-…`` flags, one selection syntax, honest ``list``."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from votabench.cli.main import app

REPO = Path(__file__).resolve().parents[1]


def _commands(cmd: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    subs = getattr(cmd, "commands", None)
    if subs is None:
        yield path, cmd
        return
    for name, sub in subs.items():
        yield from _commands(sub, (*path, name))


COMMANDS = dict(_commands(typer.main.get_command(app)))


def _names(param: Any) -> list[str]:
    return [*param.opts, *getattr(param, "secondary_opts", [])]


def test_every_command_is_found() -> None:
    want = {("eval",), ("collect",), ("submit",), ("train", "sft"), ("list",), ("leaderboard", "verify")}
    assert want <= set(COMMANDS)


@pytest.mark.parametrize("path", sorted(COMMANDS), ids=" ".join)
def test_every_option_has_help_and_no_double_negation(path: tuple[str, ...]) -> None:
    for p in COMMANDS[path].params:
        names = _names(p)
        assert not [n for n in names if n.startswith("--no-no-")], names
        if "--help" in names or getattr(p, "hidden", False):
            continue
        assert getattr(p, "help", None), f"votabench {' '.join(path)}: {names or p.name} has no help"


def _help(*args: str) -> str:
    res = CliRunner().invoke(app, [*args, "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    return res.output


def test_train_help_lists_only_the_methods_own_options() -> None:
    dpo_only = ("--beta", "--reference")
    d2po_only = ("--lambda", "--loss-mode", "--state-per-batch")
    sft, dpo, d2po = _help("train", "sft"), _help("train", "dpo"), _help("train", "d2po")
    for opt in (*dpo_only, *d2po_only):
        assert opt not in sft, opt
        assert opt in d2po, opt
    assert all(o in dpo for o in dpo_only) and not any(o in dpo for o in d2po_only)
    for text in (sft, dpo, d2po):
        assert "--no-progress" in text and "--no-no-progress" not in text


def test_eval_seed_shows_its_default() -> None:
    line = next(ln for ln in _help("eval").splitlines() if "--seed" in ln)
    assert "[default: 0]" in line


def test_submit_documents_base_model_and_notes() -> None:
    text = _help("submit")
    assert "fine-tuned method started from" in text and "Free text kept in the submission" in text


def test_eval_and_collect_select_episodes_and_workers_the_same_way() -> None:
    def selection(path: tuple[str, ...]) -> dict[str, tuple[list[str], str, bool]]:
        return {
            p.name: (_names(p), p.help, p.multiple)
            for p in COMMANDS[path].params
            if p.name in ("types", "episodes", "limit", "workers")
        }

    assert selection(("eval",)) == selection(("collect",))
    assert selection(("eval",))["episodes"][0] == ["--episodes"]
    assert "N >= 1" in selection(("collect",))["limit"][1]
    workers = {c: next(p for p in COMMANDS[(c,)].params if p.name == "workers") for c in ("eval", "collect")}
    assert workers["eval"].default == workers["collect"].default == 0
    assert "comma-separated" in selection(("eval",))["types"][1]


def _list_backends(pythonpath: list[str]) -> str:
    env = dict(os.environ, COLUMNS="200", PYTHONPATH=os.pathsep.join(pythonpath))
    r = subprocess.run(
        [sys.executable, "-m", "votabench", "list", "backends"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=True,
    )
    return next(ln for ln in r.stdout.splitlines() if "ai2thor " in ln)


def test_list_backends_says_ai2thor_is_missing_when_it_cannot_be_imported(tmp_path: Path) -> None:
    base = [str(REPO), str(REPO / "plugins")]
    if importlib.util.find_spec("ai2thor") is None:
        row = _list_backends(base)
        assert "not installed: ai2thor" in row and "votabench[thor]" in row and "available" not in row
    # A package named ai2thor on the path: now it is there.
    (tmp_path / "ai2thor").mkdir()
    (tmp_path / "ai2thor" / "__init__.py").write_text("")
    row = _list_backends([*base, str(tmp_path)])
    assert "available" in row and "not installed" not in row
