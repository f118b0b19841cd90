"""The ``eval`` and ``collect`` options are generated from the stage specs: every spec field declared as an
option is one, with the field's help and default (or the CLI default it declares), and nothing else is."""

from __future__ import annotations

import dataclasses
from typing import Any

import click
import pytest
import typer
from typer.testing import CliRunner
from votabench_treesearch.cli import CollectOptions
from votabench_treesearch.config import CollectConfig, SearchConfig

from votabench.cli.eval import EvalOptions, PolicyOptions
from votabench.cli.main import app
from votabench.cli.spec import command
from votabench.runs.runspec import ExecutorOptions, RunConfig
from votabench.spec import UNSET, Cli, cli_of, default_of, option

COMMANDS: Any = typer.main.get_command(app).commands  # type: ignore[attr-defined]
SPECS = {
    "eval": (RunConfig, PolicyOptions, EvalOptions),
    "collect": (CollectConfig, CollectOptions, ExecutorOptions),
}


@pytest.mark.parametrize("name", sorted(SPECS))
def test_each_option_is_a_spec_field_with_its_help_and_default(name: str) -> None:
    params = {p.name: p for p in COMMANDS[name].params if p.name != "help"}
    fields = {f.name: f for spec in SPECS[name] for f in dataclasses.fields(spec) if cli_of(f) is not None}
    assert set(params) == set(fields)
    for key, f in fields.items():
        p, cli = params[key], cli_of(f)
        assert cli is not None and p.help == f.metadata["help"], key
        want = default_of(f) if cli.default is UNSET else cli.default
        assert p.required == (want is dataclasses.MISSING), key
        if not p.required:
            assert p.default == want, key
    off_cli = {f.name for spec in SPECS[name] for f in dataclasses.fields(spec) if cli_of(f) is None}
    assert off_cli.isdisjoint(params)  # policy_args, ray_in_flight, judge_batch, ...


def test_the_cli_defaults_that_mean_not_given() -> None:
    eval_params = {p.name: p for p in COMMANDS["eval"].params}
    collect_params = {p.name: p for p in COMMANDS["collect"].params}
    # --observation: what an hf checkpoint records, else text; collect's --seed: no seed for the policy
    assert eval_params["observation"].default is None and RunConfig(policy="x").observation == "text"
    assert collect_params["seed"].default is None and SearchConfig().seed == 0
    assert collect_params["merge_identical"].opts == ["--merge"]
    assert collect_params["episode_alias"].hidden and collect_params["episode_alias"].opts == ["--episode"]


def test_a_spec_field_s_check_and_limits_reach_the_command() -> None:
    res = CliRunner().invoke(app, ["collect", "--tau", "9", "--limit", "1", "--out", "/nonexistent/x"])
    assert "tau=9.0: must be in [0, 5]" in str(res.exception)  # the entry point prints it as one line
    res = CliRunner().invoke(app, ["eval", "-p", "expert", "--lanes", "0"])
    assert res.exit_code == 2 and "--lanes" in res.output


def test_an_option_declared_twice_is_refused() -> None:
    @dataclasses.dataclass
    class Other:
        split: str = option("x", "Again.")
        hidden_one: int = option(1, "Not shown.", cli=Cli(hidden=True))

    def body(**values: Any) -> None:
        """A command."""

    with pytest.raises(TypeError, match="options declared twice for body: split"):
        command(body, RunConfig, Other)
    made = typer.Typer()
    made.command()(command(body, Other))
    cmd: click.Command = typer.main.get_command(made)
    assert [p.name for p in cmd.params if p.hidden] == ["hidden_one"] and cmd.help == "A command."
