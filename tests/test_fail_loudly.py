"""Imports fail loudly (issue 12.6): a broken env module or core command module is an error, not a
package that silently registers nothing."""

from __future__ import annotations

import subprocess
import sys

import pytest
import typer


def test_import_votabench_propagates_an_import_error_of_the_env_module():
    # gymnasium made unimportable: `import votabench` used to swallow the ImportError and register no env.
    code = (
        "import sys\n"
        "sys.modules['gymnasium'] = None\n"
        "try:\n"
        "    import votabench\n"
        "except ImportError as e:\n"
        "    print('ImportError', e.name)\n"
        "else:\n"
        "    print('imported')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.split() == ["ImportError", "gymnasium"], r.stdout + r.stderr


def test_import_votabench_registers_the_envs():
    import gymnasium as gym

    import votabench

    assert {"VoTaBench/Seen-v0", "VoTaBench/Unseen-v0", "VoTaBench/Train-v0"} <= set(gym.registry)
    assert isinstance(votabench.__version__, str)


def test_a_missing_core_command_module_is_an_error(monkeypatch):
    import votabench.cli.main as cli_main

    monkeypatch.setattr(cli_main, "app", typer.Typer())
    monkeypatch.setattr(cli_main, "CORE_COMMANDS", ("votabench.cli.data", "votabench.cli.no_such_command"))
    with pytest.raises(ModuleNotFoundError, match="no_such_command"):
        cli_main._register_all()
