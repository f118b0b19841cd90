"""Damaged built files: validated on load, rebuilt when the upstream files are at hand, else one line
that names the file (never "0/549 succeeded, 549 crashed", never a traceback)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from votabench.data import load
from votabench.errors import DataIntegrityError


def built(fresh_home: Path, upstream_dir: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A current build in ``fresh_home``, after which the upstream files are no longer at hand."""
    monkeypatch.setenv("VOTABENCH_SOURCE", str(upstream_dir))
    out = load.ensure_built()
    monkeypatch.delenv("VOTABENCH_SOURCE")
    load._clear_caches()
    return out


def edit(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def drop_room_type(data: dict) -> None:
    del data["scenes"][0]["room_type"]


def test_a_scene_missing_a_field_is_rebuilt_when_the_sources_are_at_hand(
    fresh_home, upstream_dir, monkeypatch
):
    out = built(fresh_home, upstream_dir, monkeypatch)
    edit(out / "scenes.json", drop_room_type)
    monkeypatch.setenv("VOTABENCH_SOURCE", str(upstream_dir))
    assert len(load.all_scenes()) == 120
    assert "room_type" in json.loads((out / "scenes.json").read_text())["scenes"][0]  # repaired


def test_a_build_without_the_icl_examples_gets_them_when_the_sources_are_at_hand(
    fresh_home, upstream_dir, monkeypatch
):
    out = built(fresh_home, upstream_dir, monkeypatch)
    examples = load.load_icl_examples()
    (out / "icl-examples.json").unlink()  # as a build of an older votabench, or a deleted file
    load._clear_caches()
    monkeypatch.setenv("VOTABENCH_SOURCE", str(upstream_dir))
    assert load.load_icl_examples() == examples and (out / "icl-examples.json").is_file()


@pytest.mark.parametrize(
    ("name", "change", "expected"),
    [
        ("scenes.json", drop_room_type, "scenes[0.room_type]: Field required"),
        ("episodes-seen.json", lambda d: d["episodes"][3].update(scene="abc"), "episodes[3.scene]"),
        ("episodes-seen.json", lambda d: d["episodes"].__setitem__(0, 5), "episodes[0]"),
        ("episodes-seen.json", lambda d: d.pop("episodes"), "no 'episodes' list"),
        ("episodes-seen.json", lambda d: d["episodes"][1]["goal"].pop("object"), "episodes[1.goal.object]"),
        ("icl-examples.json", lambda d: d["examples"][2].pop("steps"), "examples[2.steps]: Field required"),
        ("icl-examples.json", lambda d: d.update(examples=[]), "no ICL examples"),
    ],
    ids=[
        *["scene-missing-field", "episode-bad-type", "episode-not-an-object", "no-list", "goal-missing"],
        *["example-missing-steps", "no-examples"],
    ],
)
def test_without_sources_a_damaged_file_stops_loading_naming_it(
    fresh_home, upstream_dir, monkeypatch, name, change, expected
):
    out = built(fresh_home, upstream_dir, monkeypatch)
    edit(out / name, change)
    read = {"scenes.json": lambda: load.load_scene(1), "icl-examples.json": load.load_icl_examples}
    with pytest.raises(DataIntegrityError) as e:
        read.get(name, lambda: load.load_episodes("seen"))()
    msg = str(e.value)
    assert str(out / name) in msg and expected in msg and "votabench data build --force" in msg, msg


def test_eval_on_damaged_data_is_one_line_not_a_run_of_crashes(fresh_home, upstream_dir, monkeypatch):
    out = built(fresh_home, upstream_dir, monkeypatch)
    edit(out / "scenes.json", drop_room_type)
    (out / "episodes-unseen.json").write_text('{"episodes": [')  # truncated
    env = {k: v for k, v in os.environ.items() if k != "VOTABENCH_SOURCE"}
    for split, bad in (("seen", "scenes.json"), ("unseen", "episodes-unseen.json")):
        args = ["eval", "--policy", "replay", "--split", split, "--limit", "5", "--no-progress"]
        p = subprocess.run([sys.executable, "-m", "votabench", *args, "--out", str(fresh_home / split)],
                           capture_output=True, text=True, env=env, timeout=120)  # fmt: skip
        assert p.returncode == 2, p.stdout + p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and bad in lines[0] and "built file is damaged" in lines[0], p.stderr
        assert (
            not (fresh_home / split / "episodes.jsonl").is_file()
            or not (fresh_home / split / "episodes.jsonl").read_text()
        )
