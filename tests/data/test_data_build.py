"""Building from a source copy: verification, malformed files, stale builds, first-use behaviour."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from votabench.data import load, paths
from votabench.data.build import BuildReport, build, build_episodes, build_scenes, verify_sources
from votabench.data.sources import LAYOUT_DIR, RESOURCE_FILES, SPLITS_FILE, source_files
from votabench.errors import DataIntegrityError, DataNotFoundError


@pytest.fixture
def source_copy(upstream_dir: Path, tmp_path: Path) -> Path:
    """A writable source folder: symlinks to the shared copy, so single files can be replaced."""
    root = tmp_path / "src"
    for f in source_files():
        p = root / f.path
        p.parent.mkdir(parents=True, exist_ok=True)
        p.symlink_to(upstream_dir / f.path)
    return root


def _replace(root: Path, rel: str, text: str) -> Path:
    p = root / rel
    p.unlink()
    p.write_text(text)
    return p


def test_truncated_source_file_is_named_with_what_was_expected(source_copy):
    rel = RESOURCE_FILES["seen"]
    original = (source_copy / rel).read_text()
    p = _replace(source_copy, rel, original[: len(original) // 2])
    with pytest.raises(DataIntegrityError) as e:
        verify_sources(source_copy)
    msg = str(e.value)
    assert str(p) in msg and "expected sha256" in msg and "not valid JSON" in msg and "truncated" in msg
    # Unverified builds (development copies) still fail with the file and the expected shape.
    with pytest.raises(DataIntegrityError) as e:
        build_episodes(source_copy, BuildReport())
    assert str(p) in str(e.value) and "not valid JSON" in str(e.value) and "'NL steps'" in str(e.value)


def test_missing_source_file_is_named(source_copy):
    (source_copy / SPLITS_FILE).unlink()
    with pytest.raises(
        DataIntegrityError, match=r"1 pinned file\(s\) missing \(alfred/data/splits/dec14.json\)"
    ):
        verify_sources(source_copy)


def test_not_a_folder(tmp_path):
    with pytest.raises(DataIntegrityError, match="is not a folder"):
        verify_sources(tmp_path / "nowhere")


@pytest.mark.parametrize(
    ("rel", "text", "expected"),
    [
        (SPLITS_FILE, "[]", "lists under 'train', 'valid_seen' and 'valid_unseen'"),
        (
            SPLITS_FILE,
            json.dumps({"train": [], "valid_seen": [{"task": 3}], "valid_unseen": []}),
            "valid_seen[0] to have 'task' (str) and 'repeat_idx' (int)",
        ),
        (
            SPLITS_FILE,
            json.dumps(
                {
                    "train": [],
                    "valid_seen": [{"task": "bad-folder/trial_x", "repeat_idx": 0}],
                    "valid_unseen": [],
                }
            ),
            "is not <type>-<Object>-<MRecep>-<Parent>-<scene>",
        ),
        (RESOURCE_FILES["unseen"], json.dumps([{"task id": "t"}]), "entry 0 to have 'task id' (str)"),
    ],
)
def test_malformed_source_files(source_copy, rel, text, expected):
    p = _replace(source_copy, rel, text)
    with pytest.raises(DataIntegrityError) as e:
        build_episodes(source_copy, BuildReport())
    assert str(p) in str(e.value) and expected in str(e.value)


def test_dec14_entry_without_resource_annotation(source_copy, upstream_dir):
    dec14 = json.loads((upstream_dir / SPLITS_FILE).read_text())
    first = dec14["valid_seen"][0]
    dec14["valid_seen"].insert(0, {**first, "repeat_idx": 99})
    _replace(source_copy, SPLITS_FILE, json.dumps(dec14))
    with pytest.raises(DataIntegrityError, match=r"expected an entry 99 for trial .* found \d+"):
        build_episodes(source_copy, BuildReport())


@pytest.mark.parametrize(
    ("suffix", "text", "expected"),
    [
        ("objects", '{"a": 1}', "a list of strings"),
        ("openable", '{"Cabinet|1|2|3": [1, 2]}', "to map to [x, z, rotation, horizon] numbers"),
        ("openable", '{"Cabinet": [1, 2, 3, 4]}', "to be an AI2-THOR id with 4 or 5 '|' parts"),
    ],
)
def test_malformed_layout_files(source_copy, suffix, text, expected):
    p = _replace(source_copy, f"{LAYOUT_DIR}/FloorPlan7-{suffix}.json", text)
    with pytest.raises(DataIntegrityError) as e:
        build_scenes(source_copy, BuildReport())
    assert str(p) in str(e.value) and expected in str(e.value)


def test_stale_build_is_detected_and_rebuilt(fresh_home, upstream_dir, monkeypatch):
    monkeypatch.setenv("VOTABENCH_SOURCE", str(upstream_dir))
    out = load.ensure_built()
    meta_path = out / "build.json"
    meta = json.loads(meta_path.read_text())
    assert load.build_status(out) is not None

    for stale in ({"format_version": meta["format_version"] - 1}, {"sources_digest": "0" * 64}):
        meta_path.write_text(json.dumps({**meta, **stale}))
        assert load.build_status(out) is None
        load.ensure_built()
        assert json.loads(meta_path.read_text())["sources_digest"] == meta["sources_digest"]
        assert load.build_status(out) is not None


def test_damaged_built_file_is_rebuilt_on_load(fresh_home, upstream_dir, monkeypatch):
    monkeypatch.setenv("VOTABENCH_SOURCE", str(upstream_dir))
    out = load.ensure_built()
    (out / "episodes-seen.json").write_text('{"episodes": [')
    load._clear_caches()
    assert len(load.load_episodes("seen")) == 549


def test_no_data_anywhere_says_which_command_to_run(fresh_home, monkeypatch):
    monkeypatch.setenv("VOTABENCH_OFFLINE", "1")
    with pytest.raises(DataNotFoundError) as e:
        load.load_episodes("seen")
    msg = str(e.value)
    assert "votabench data download" in msg and "votabench data build --source DIR" in msg
    assert not (fresh_home / "built").exists()


def test_first_use_downloads_automatically_then_builds(http_upstream, fresh_home, monkeypatch):
    monkeypatch.setenv("VOTABENCH_BASE_URL", http_upstream.url)
    monkeypatch.delenv("VOTABENCH_OFFLINE", raising=False)  # CI sets it; this test downloads from loopback
    assert len(load.load_episodes("unseen")) == 646
    assert load.downloaded_complete()
    assert json.loads((paths.built_dir() / "build.json").read_text())["source"] == str(paths.upstream_dir())


def test_first_use_without_network_fails_with_the_commands(fresh_home, monkeypatch):
    monkeypatch.setenv("VOTABENCH_BASE_URL", "http://127.0.0.1:9")  # connection refused
    monkeypatch.delenv("VOTABENCH_OFFLINE", raising=False)
    with pytest.raises(DataNotFoundError) as e:
        load.ensure_built()
    msg = str(e.value)
    assert msg.startswith("automatic download failed") and "votabench data download" in msg


def test_build_writes_versioned_files(tmp_path, upstream_dir):
    report = build(upstream_dir, tmp_path)
    assert report.counts == {"seen": 549, "unseen": 646, "train": 14529, "scenes": 120}
    files = ("episodes-seen.json", "episodes-unseen.json", "episodes-train.json", "scenes.json")
    for name in (*files, "icl-examples.json"):
        head = json.loads((tmp_path / name).read_text())
        assert load.is_current(head)
    meta = json.loads((tmp_path / "build.json").read_text())
    assert meta["per_type"]["seen"]["Heat & Place"] == {
        "episodes": 107,
        "mean_expert_length": pytest.approx(18.3458, abs=1e-4),
    }
    assert not list(tmp_path.glob(".*.tmp"))  # no temp files left behind
