"""Runs that start wrong leave nothing behind; partial runs say so; small holes in option checking.

Issue 11 items 7 and 8, issue 16 item 17.
"""

from __future__ import annotations

import json
import socket

import pytest

from votabench.cli.failures import run_app
from votabench.cli.main import app
from votabench.policies.base import PolicyOutput
from votabench.runner import RunConfig, RunError, Runner


def _eval(*args: str) -> int:
    return run_app(app, ["eval", *args, "--no-progress"])


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again when the block ends: nothing listens there


# ------------------------------------------------------------------------- 11.8 failed starts
@pytest.mark.parametrize(
    "args",
    [
        ["-p", "expert", "--policy-arg", "nosuch=1"],
        ["-p", "hf"],  # no --model
        ["-p", "openai", "--model", "m", "--base-url", "http://127.0.0.1:{port}/v1"],  # server down
        ["-p", "expert", "--backend", "nosuchbackend"],
        ["-p", "expert", "--workers", "2", "--policy-arg", "nosuch=1"],
    ],
    ids=["bad-policy-arg", "hf-without-model", "server-down", "unknown-backend", "workers-bad-arg"],
)
def test_a_failed_start_leaves_no_run_folder(args, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    args = [a.format(port=_closed_port()) for a in args]
    assert _eval(*args, "--limit", "2") != 0  # default folder: runs/<policy>-<split>-<time>
    assert _eval(*args, "--limit", "2", "--out", str(tmp_path / "deep" / "run")) != 0
    assert not list(tmp_path.iterdir())
    assert len(capsys.readouterr().err.strip().splitlines()) == 2  # one line each


def test_a_backend_that_cannot_start_leaves_no_run_folder(tmp_path, monkeypatch):
    from votabench.registry import backends

    def broken(**options):
        raise RuntimeError("simulator binary not found")

    monkeypatch.setitem(backends._loaded, "broken-for-test", broken)
    with pytest.raises(RunError, match=r"cannot start backend 'broken-for-test'.*binary not found"):
        Runner(RunConfig(policy="expert", backend="broken-for-test", limit=2), tmp_path / "run").run()
    assert not (tmp_path / "run").exists()


class _RaisesOnAct:
    name = "raises"

    def act(self, inputs):
        raise ConnectionError("server went away")


def test_a_policy_that_starts_then_fails_is_a_recorded_run(tmp_path):
    res = Runner(RunConfig(policy="raises", limit=3), tmp_path / "run", policy=_RaisesOnAct()).run()
    assert res.summary["n_episodes"] == 3 and res.summary["n_crashed"] == 3
    assert len((tmp_path / "run" / "episodes.jsonl").read_text().splitlines()) == 3


def test_an_empty_folder_given_by_the_user_is_left_as_it_was(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    assert _eval("-p", "expert", "--policy-arg", "nosuch=1", "--out", str(out)) != 0
    assert out.is_dir() and not list(out.iterdir())


# ------------------------------------------------------------------------------ 11.7 partial runs
def test_partial_run_is_flagged_in_summary_and_report(tmp_path, capsys):
    out = tmp_path / "run"
    cfg = RunConfig(policy="expert", split="seen", limit=20, lanes=1)
    runner = Runner(cfg, out, progress=False)
    runner.on_record = lambda rec: runner.stop() if len(runner.records) >= 7 else None
    res = runner.run()
    summary = json.loads((out / "summary.json").read_text())
    assert res.interrupted and summary["interrupted"]
    assert summary["complete"] is False and summary["n_selected"] == 20 and summary["n_recorded"] == 7

    code = run_app(app, ["report", str(out), "--no-plots", "--trajectories", "0"])
    captured = capsys.readouterr()
    assert code == 0
    assert "7 of 20 episodes (partial run)" in captured.out  # the table's title
    warnings = [ln for ln in captured.err.splitlines() if "partial run" in ln]
    assert len(warnings) == 1 and "7 of 20 selected episodes" in warnings[0] and "--resume" in warnings[0]
    md = (out / "report" / "report.md").read_text()
    assert md.splitlines()[2].startswith("> **Partial run**: 7 of 20 selected episodes are recorded")
    rep = json.loads((out / "report" / "analysis.json").read_text())["summary"]
    assert rep["complete"] is False and rep["n_selected"] == 20 and rep["n_recorded"] == 7

    # finished: no banner, no warning
    assert (
        _eval(
            "-p", "expert", "--split", "seen", "--limit", "20", "--lanes", "1", "--out", str(out), "--resume"
        )
        == 0
    )
    assert json.loads((out / "summary.json").read_text())["complete"] is True
    capsys.readouterr()
    assert run_app(app, ["report", str(out), "--no-plots", "--trajectories", "0"]) == 0
    captured = capsys.readouterr()
    assert "partial run" not in captured.err
    assert "Partial run" not in (out / "report" / "report.md").read_text()


def test_report_does_not_count_bogus_or_foreign_lines(tmp_path, capsys):
    out = tmp_path / "run"
    Runner(RunConfig(policy="expert", split="seen", limit=5), out, progress=False).run()
    with (out / "episodes.jsonl").open("a") as f:
        f.write('{"episode_id": "x"}\n')  # not an episode record
        first = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
        f.write(json.dumps({**first, "episode_id": "not-selected"}) + "\n")  # not in the run's selection
    assert run_app(app, ["report", str(out), "--no-plots", "--trajectories", "0"]) == 0
    captured = capsys.readouterr()
    assert "expert: 5 episodes" in captured.out and "partial run" not in captured.err
    assert "skipped 1 unreadable line(s)" in captured.err and "[6]" in captured.err
    assert "'not-selected'" in captured.err
    assert json.loads((out / "report" / "analysis.json").read_text())["summary"]["n_episodes"] == 5


# ----------------------------------------------------------------------------- 16.17 small holes
def test_repeated_episode_ids_run_once_and_the_run_completes(tmp_path):
    from votabench.data import load_episodes

    eid = load_episodes("seen")[0].id
    out = tmp_path / "run"
    assert _eval("-p", "expert", "--episodes", f"{eid},{eid}", "--episodes", eid, "--out", str(out)) == 0
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["n_selected"] == 1
    assert RunConfig(policy="expert", episodes=["a", "b", "a"]).episodes == ["a", "b"]


def test_out_in_an_unrelated_folder_is_refused_and_untouched(tmp_path, capsys):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "summary.json").write_text("my own notes\n")
    (out / "chapter1.tex").write_text("...")
    assert _eval("-p", "expert", "--limit", "2", "--out", str(out)) == 2
    assert "holds no votabench run" in capsys.readouterr().err
    assert (out / "summary.json").read_text() == "my own notes\n" and sorted(
        p.name for p in out.iterdir()
    ) == [
        "chapter1.tex",
        "summary.json",
    ]
    (tmp_path / "train-out").mkdir()
    (tmp_path / "train-out" / "manifest.json").write_text('{"kind": "training"}')
    assert _eval("-p", "expert", "--limit", "2", "--out", str(tmp_path / "train-out")) == 2
    assert "not a valid run manifest" in capsys.readouterr().err


def test_resume_refuses_changed_timeouts(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["-p", "expert", "--limit", "3", "--out", str(out)]
    assert _eval(*base, "--episode-timeout", "60") == 0
    assert _eval(*base, "--resume", "--episode-timeout", "5") == 2
    assert "episode_timeout (was 60.0, now 5.0)" in capsys.readouterr().err
    assert _eval(*base, "--resume", "--episode-timeout", "60", "--step-timeout", "9") == 2
    assert "step_timeout (was 300.0, now 9.0)" in capsys.readouterr().err
    assert _eval(*base, "--resume", "--episode-timeout", "60") == 0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("seed", -1),
        ("seed", 1.5),
        ("seed", True),
        ("episode_timeout", -1.0),
        ("episode_timeout", float("nan")),
        ("step_timeout", 0.0),
        ("step_timeout", float("inf")),
    ],
)
def test_run_config_refuses_bad_values(field, value):
    with pytest.raises(RunError, match=field):
        RunConfig(policy="expert", **{field: value})


class _RawIsNotText:
    name = "raw-int"

    def act(self, inputs):
        return [PolicyOutput(step="find apple", raw=123) for _ in inputs]  # type: ignore[arg-type]


def test_a_non_string_raw_is_the_policys_error(tmp_path):
    r = Runner(RunConfig(policy="raw-int", limit=2), None, policy=_RawIsNotText(), progress=False)
    r.run()
    for rec in r.records:
        assert rec.error is None  # not a crash of the backend
        step = rec.steps[0]
        assert step.kind == "invalid" and step.policy_error == "policy output's raw is int, not str"


def test_gym_reset_checks_its_options():
    import gymnasium as gym

    import votabench  # noqa: F401 - registers the envs

    env = gym.make("VoTaBench/Seen-v0")
    with pytest.raises(TypeError, match="takes a dict"):
        env.reset(options="x")
    with pytest.raises(ValueError, match=r"layout_seed must be an integer >= 0, not 1\.7"):
        env.reset(options={"layout_seed": 1.7})
    with pytest.raises(ValueError, match="layout_seed"):
        env.reset(options={"layout_seed": -2})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"episdoe": "x"})
    _, info = env.reset(options={"layout_seed": 3})
    assert info["layout_seed"] == 3
    env.close()


def test_load_episodes_names_unknown_types_and_splits():
    from votabench.data import load_episodes
    from votabench.errors import OptionError

    with pytest.raises(OptionError, match=r"unknown task type\(s\) 'zzz'.*Heat & Place"):
        load_episodes("seen", types=["zzz"])
    with pytest.raises(OptionError, match="choose one of seen, unseen, train"):
        load_episodes("valid")
    assert len(load_episodes("seen", types=["heat & place", "pick_cool_then_place_in_recep"])) > 0
