"""``--limit`` has one meaning in every command (issue 21.13): the first N episodes, N >= 1; left out,
every episode. ``eval --limit 0`` exited 0 with a run folder and no episodes, ``fidelity --limit 0`` ran
everything and ``collect --limit 0`` was refused: now 0 is refused everywhere, before any work."""

from __future__ import annotations

import pytest

from votabench.cli.failures import run_app
from votabench.cli.main import app
from votabench.loop.fidelity import select_episodes
from votabench.runner import RunConfig, RunError


@pytest.mark.parametrize(
    "argv",
    [
        ["eval", "--policy", "expert", "--split", "seen"],
        ["collect", "--policy", "noisy-expert", "--judge", "oracle", "--split", "train"],
        ["fidelity", "--split", "seen", "--seeds", "0"],
    ],
)
@pytest.mark.parametrize("limit", ["0", "-3"])
def test_limit_below_one_is_refused_by_every_command(argv, limit, tmp_path, capsys):
    out = tmp_path / "out"
    extra = [] if argv[0] == "fidelity" else ["--out", str(out)]
    code = run_app(app, [*argv, "--limit", limit, *extra])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "--limit" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert ">=1" in err.replace(" ", "") or "greater than or equal to 1" in err
    assert not out.exists()


def test_the_python_api_refuses_zero_too_and_names_no_flag():
    with pytest.raises(RunError, match=r"limit must be an integer >= 1") as e:
        RunConfig(policy="expert", limit=0)
    assert "--" not in str(e.value)
    with pytest.raises(ValueError, match=r"limit must be an integer >= 1"):
        select_episodes("seen", 0)


def test_limit_n_takes_the_first_n_in_every_command(tmp_path, capsys):
    assert len(select_episodes("valid", 2)) == 4  # the first 2 of each split of valid
    assert len(select_episodes("seen")) == len(select_episodes("seen", 10_000))
    code = run_app(app, ["fidelity", "--split", "seen", "--seeds", "0", "--limit", "1"])
    assert code == 0, capsys.readouterr().err
    assert "(1/1)" in capsys.readouterr().out
