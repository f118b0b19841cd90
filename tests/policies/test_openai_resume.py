"""``eval --resume`` compares the resolved configuration, not only the flags (issue 21, item 4).

A model or base URL taken from ``$OPENAI_BASE_URL`` or the server's ``/models``, a template file edited in
place, another base-URL query value: each resumed silently before, mixing two models or two prompts in
one run that ended ``complete``. Each first run here fails every request (a server that is down), so its
episodes are infra errors that a resume runs again; the resume is then made with one thing changed.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("aiohttp", reason="the [openai] extra is not installed")

from typer.testing import CliRunner

from votabench.cli.main import app
from votabench.runs.records import RunManifest

DONE = "Reasoning: finished.\nAction: done\nObject: none"


def _eval(out: Path, *args: str, env: dict[str, str] | None = None):
    return CliRunner().invoke(app, [
        "eval", "--policy", "openai", "--split", "seen", "--limit", "3", "--prompt-mode", "zero-shot",
        "--policy-arg", "max_retries=0", "--policy-arg", "backoff=0.01", "--no-progress",
        "--out", str(out), *args], env=env)  # fmt: skip


def _server(chat_server, reply_cls, up: dict[str, bool]):
    return chat_server(lambda body, i: reply_cls(DONE) if up["up"] else reply_cls(status=503))


def _first_run(out: Path, *args: str, env: dict[str, str] | None = None) -> RunManifest:
    r = _eval(out, *args, env=env)
    assert r.exit_code == 3, r.output  # every episode an infra error: the resume runs them again
    return RunManifest.model_validate_json((out / "manifest.json").read_text())


def _refused(r, *words: str) -> str:
    assert r.exit_code != 0 and isinstance(r.exception, Exception), r.output
    msg = str(r.exception)
    assert msg.startswith("cannot resume ") and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


def _complete(out: Path) -> bool:
    return bool(json.loads((out / "summary.json").read_text())["complete"])


def test_a_base_url_from_the_environment_is_recorded_and_compared(chat_server, reply_cls, tmp_path):
    up = {"up": False}
    a, b = _server(chat_server, reply_cls, up), _server(chat_server, reply_cls, up)
    out = tmp_path / "run"
    m = _first_run(out, env={"OPENAI_BASE_URL": a.url})
    assert m.resolved is not None and m.resolved["base_url"] == a.url
    assert m.resolved["model"] == "served-model"  # no --model: the one the server lists
    up["up"] = True
    r = _eval(out, "--resume", env={"OPENAI_BASE_URL": b.url})
    _refused(r, f"resolved.base_url (was '{a.url}', now '{b.url}') differs from the recorded run")
    assert b.requests == [] and not _complete(out)
    r = _eval(out, "--resume", env={"OPENAI_BASE_URL": a.url})  # the recorded server: it finishes
    assert r.exit_code == 0, r.output
    assert _complete(out)


def test_another_model_listed_by_the_server_is_refused(chat_server, reply_cls, tmp_path):
    up = {"up": False}
    server = _server(chat_server, reply_cls, up)
    out = tmp_path / "run"
    _first_run(out, "--base-url", server.url)
    up["up"] = True
    server.models = [{"id": "another-model", "object": "model"}]  # the server was restarted with it
    n = len(server.requests)
    r = _eval(out, "--base-url", server.url, "--resume")
    _refused(r, "resolved.model (was 'served-model', now 'another-model')")
    assert len(server.requests) == n  # refused before any chat request


def test_the_same_served_name_on_another_checkpoint_is_refused(chat_server, reply_cls, tmp_path):
    up = {"up": False}
    server = _server(chat_server, reply_cls, up)
    server.models = [{"id": "M", "object": "model", "root": "/ckpt/step-100", "created": 1}]
    out = tmp_path / "run"
    _first_run(out, "--base-url", server.url, "--model", "M")
    up["up"] = True
    server.models = [{"id": "M", "object": "model", "root": "/ckpt/step-900", "created": 2}]
    r = _eval(out, "--base-url", server.url, "--model", "M", "--resume")
    _refused(r, "resolved.model_listing.root (was '/ckpt/step-100', now '/ckpt/step-900')")
    server.models = [{"id": "M", "object": "model", "root": "/ckpt/step-100", "created": 3}]
    r = _eval(out, "--base-url", server.url, "--model", "M", "--resume")  # `created` is not identity
    assert r.exit_code == 0, r.output


def test_a_template_edited_in_place_is_refused(chat_server, reply_cls, tmp_path):
    up = {"up": False}
    server = _server(chat_server, reply_cls, up)
    template = tmp_path / "prompt.txt"
    template.write_text("Goal: {goal}\nAnswer with Action and Object.\n")
    out = tmp_path / "run"
    args = ("--base-url", server.url, "--model", "M", "--policy-arg", f"template={template}")
    _first_run(out, *args)
    up["up"] = True
    template.write_text("Goal: {goal}\nThink twice, then answer with Action and Object.\n")
    r = _eval(out, *args, "--resume")
    _refused(r, "recipe.template_sha256 (was ")


def test_another_query_value_is_refused_but_a_rotated_key_is_not(chat_server, reply_cls, tmp_path):
    up = {"up": False}
    server = _server(chat_server, reply_cls, up)
    out = tmp_path / "run"
    first = f"{server.url}?api-version=2024-02-01&key=first-key-123456"
    m = _first_run(out, "--base-url", first, "--model", "M")
    assert m.config.policy_args["base_url"] == f"{server.url}?api-version=***&key=***"  # as before
    text = (out / "manifest.json").read_text()
    assert "2024-02-01" not in text and "first-key-123456" not in text  # identity, no secret
    up["up"] = True
    other = f"{server.url}?api-version=2024-06-01&key=first-key-123456"
    r = _eval(out, "--base-url", other, "--model", "M", "--resume")
    _refused(r, "resolved.base_url (was ")
    rotated = f"{server.url}?api-version=2024-02-01&key=rotated-key-654321"
    r = _eval(out, "--base-url", rotated, "--model", "M", "--resume")
    assert r.exit_code == 0, r.output
    assert _complete(out) and "rotated-key" not in (out / "manifest.json").read_text()


def test_a_run_recorded_before_resolved_configurations_still_resumes(chat_server, reply_cls, tmp_path):
    up = {"up": False}
    server = _server(chat_server, reply_cls, up)
    out = tmp_path / "run"
    _first_run(out, "--base-url", server.url, "--model", "M")
    data = json.loads((out / "manifest.json").read_text())
    data.pop("resolved")
    data.pop("recipe")
    (out / "manifest.json").write_text(json.dumps(data))  # as an older votabench wrote it
    up["up"] = True
    r = _eval(out, "--base-url", server.url, "--model", "M", "--resume")
    assert r.exit_code == 0, r.output
