"""The store of the cache of model calls (:mod:`votabench.policies.cache`): keys, draws, concurrent
writers in several processes, stats and clear."""

from __future__ import annotations

import multiprocessing
import sqlite3
from pathlib import Path

from PIL import Image

from votabench.policies.cache import FILE_NAME, CallCache, Draws, checkpoint_digest, request_key

MODEL = {"model": "M", "base_url": "http://127.0.0.1:8000/v1"}


def _msgs(url: str) -> list[dict[str, object]]:
    return [{"role": "user", "content": [{"type": "image_url", "image_url": {"url": url}},
                                         {"type": "text", "text": "go"}]}]  # fmt: skip


def _key(kind: str = "openai-chat", model: object = None, image: str = "AAAA", **settings: object) -> str:
    msgs = _msgs(f"data:image/png;base64,{image}")
    return request_key(kind, model or MODEL, msgs, {"temperature": 0.0, **settings})  # type: ignore[arg-type]


def test_the_key_covers_what_decides_an_answer_and_nothing_else() -> None:
    assert _key() == _key(seed=None)  # a None setting is one not given
    others = [
        _key(model={**MODEL, "model": "N"}),
        _key(model={**MODEL, "base_url": "http://other/v1"}),
        _key(image="AAAB"),
        _key(max_tokens=9),
        _key(draw=1),
        _key("hf-generate"),
    ]
    assert len({_key(), *others}) == 7


def test_draws_count_identical_requests() -> None:
    d = Draws()
    assert [d.next("a"), d.next("a"), d.next("b"), d.next("a")] == [0, 1, 0, 2]
    assert Draws().next("a") == 0  # a new run meets the same stored draws


def test_get_put_hits_misses_stats_and_clear(tmp_path: Path) -> None:
    c = CallCache(tmp_path / "c")
    assert c.get("k") is None
    c.put("k", {"contents": ["x"]}, kind="openai-chat", model="M @ url")
    c.put("j", {"contents": ["y"]}, kind="hf-generate", model="sha256:abc")
    assert c.get("k") == {"contents": ["x"]} and c.get("k") == {"contents": ["x"]}
    assert c.counts() == {"hits": 2, "misses": 1, "errors": 0}
    s = c.stats()
    assert (s.entries, s.hits) == (2, 2) and s.size_bytes > 0
    assert [(m.kind, m.model, m.entries, m.hits) for m in s.by_model] == [
        ("hf-generate", "sha256:abc", 1, 0), ("openai-chat", "M @ url", 1, 2)]  # fmt: skip
    assert c.clear(model="M @ url") == 1 and c.get("k") is None and c.get("j") is not None
    assert c.clear() == 1 and c.stats().entries == 0
    mode = sqlite3.connect(tmp_path / "c" / FILE_NAME).execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"


def test_a_damaged_store_never_fails_a_call(tmp_path: Path) -> None:
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / FILE_NAME).write_bytes(b"not a database at all" * 100)
    c = CallCache(tmp_path / "c")
    assert c.get("k") is None
    c.put("k", {"contents": ["x"]}, kind="openai-chat", model="M")
    assert c.errors == 2 and c.misses == 1


def _writer(directory: str, worker: int, n: int) -> None:
    c = CallCache(directory)
    for i in range(n):
        c.put(f"{worker}-{i}", {"contents": [f"answer {worker} {i}"]}, kind="openai-chat", model="M")
        c.get(f"{(worker + 1) % 4}-{i}")  # reads of another writer's keys, in flight together
    assert c.errors == 0, c.counts()


def test_processes_write_one_cache_together(tmp_path: Path) -> None:
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(str(tmp_path / "c"), w, 150)) for w in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0, 0, 0, 0]
    c = CallCache(tmp_path / "c")
    assert c.stats().entries == 600
    assert all(c.get(f"{w}-{i}") == {"contents": [f"answer {w} {i}"]} for w in range(4) for i in range(150))


def test_a_checkpoint_is_known_by_its_content(tmp_path: Path) -> None:
    ck = tmp_path / "ck"
    ck.mkdir()
    (ck / "config.json").write_text("{}")
    (ck / "model.safetensors").write_bytes(b"weights-1")
    c = CallCache(tmp_path / "c")
    first = checkpoint_digest(ck, c)
    copy = tmp_path / "copy"
    copy.mkdir()
    for f in ck.iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    assert checkpoint_digest(copy, c) == first  # another path, the same content
    (copy / "model.safetensors").write_bytes(b"weights-2")
    assert checkpoint_digest(copy, c) != first


def test_images_are_keyed_by_content() -> None:
    from votabench.policies.cache import image_digest

    a, b = Image.new("RGB", (4, 4), "red"), Image.new("RGB", (4, 4), "red")
    assert image_digest(a) == image_digest(b) != image_digest(Image.new("RGB", (4, 4), "blue"))


def test_the_cache_command_shows_and_clears(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from votabench.cli.main import app

    c = CallCache(tmp_path / "c")
    for i in range(3):
        c.put(f"k{i}", {"contents": [str(i)]}, kind="openai-chat", model="M @ http://127.0.0.1:1/v1")
    c.get("k0")
    c.close()
    r = CliRunner().invoke(app, ["cache", "stats", "--cache", str(tmp_path / "c")])
    assert r.exit_code == 0, r.output
    assert "3 stored answers, 1 served from the cache" in r.output and "M @ http://127.0.0.1:1/v1" in r.output
    r = CliRunner().invoke(app, ["cache", "clear"], env={"VOTABENCH_CACHE": str(tmp_path / "c")})
    assert r.exit_code == 0 and "3 stored answers deleted" in r.output, r.output
    assert CallCache(tmp_path / "c").stats().entries == 0
    r = CliRunner().invoke(app, ["cache", "stats"], env={"VOTABENCH_CACHE": ""})
    assert r.exit_code != 0 and "no cache directory" in str(r.exception or r.output)


def test_the_runner_names_the_cache_by_an_absolute_path(tmp_path: Path, monkeypatch) -> None:
    from votabench.runner import RunConfig, Runner

    monkeypatch.chdir(tmp_path)
    assert Runner(RunConfig(policy="expert", cache="calls"), None).cfg.cache == str(tmp_path / "calls")
    monkeypatch.setenv("VOTABENCH_CACHE", "from-env")  # workers and actors get it through the config
    assert Runner(RunConfig(policy="expert"), None).cfg.cache == str(tmp_path / "from-env")
    monkeypatch.delenv("VOTABENCH_CACHE")
    assert Runner(RunConfig(policy="expert"), None).cfg.cache is None
