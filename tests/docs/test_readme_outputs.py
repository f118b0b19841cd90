"""The README's commands write only where ``.gitignore`` covers (issue 21.13): the end-to-end chain wrote
``ckpt/`` and ``data/`` into the checkout, where ``git status`` then showed a model and a data set."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _ignored_top_folders() -> set[str]:
    lines = (REPO / ".gitignore").read_text().splitlines()
    return {
        ln.strip().strip("/") for ln in lines if ln.strip().endswith("/") and not ln.startswith(("!", "#"))
    }


def _readme_outputs() -> list[str]:
    text = (REPO / "README.md").read_text()
    outs = []
    for block in re.findall(r"```(?:bash|console)\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line.split("#", 1)[0])
            if words[:1] != ["votabench"]:
                continue
            outs += [words[i + 1] for i, w in enumerate(words[:-1]) if w == "--out"]
    return outs


def test_every_output_folder_of_the_readme_is_ignored_by_git():
    outs = _readme_outputs()
    assert len(outs) >= 4, outs  # the chain: tiny model, collect, sft, d2po
    ignored = _ignored_top_folders()
    assert "runs" in ignored
    assert {o: Path(o).parts[0] for o in outs if Path(o).parts[0] not in ignored} == {}


def test_the_readme_chain_reads_what_it_wrote():
    outs = set(_readme_outputs())
    text = (REPO / "README.md").read_text().replace("\\\n", " ")
    for flag in ("--model", "--data"):
        for used in re.findall(rf"votabench (?:train|eval)[^\n]*?{flag} (\S+)", text):
            if "/" in used and not used.startswith(("Qwen/", "PATH/")):
                assert used in outs, (flag, used)
