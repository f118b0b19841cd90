"""``ai2thor`` reaches the backend registry through the ``votabench.backends`` entry-point group, lazily.

The core registers only ``symbolic`` itself. The shared development venv sees a new entry point only
after ``pip install -e .``; the tests here check the declaration, its target, the registry's lazy
discovery through an installed fixture distribution, and (once reinstalled) the real install.
"""

from __future__ import annotations

import importlib.metadata as md
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from votabench_thor import AI2ThorBackend

from votabench import registry
from votabench.registry import Registry

REPO = Path(__file__).resolve().parents[2]
SPEC = "votabench_thor.backend:AI2ThorBackend"


def _declared() -> dict[str, str]:
    tomllib = pytest.importorskip("tomllib")
    data = tomllib.loads((REPO / "pyproject.toml").read_text())
    return data["project"]["entry-points"]["votabench.backends"]


def test_pyproject_declares_the_entry_point_and_it_loads():
    assert _declared() == {"ai2thor": SPEC}
    ep = md.EntryPoint("ai2thor", SPEC, "votabench.backends")
    assert ep.load() is AI2ThorBackend


def test_the_thor_extra_pins_the_ai2thor_release_alfred_uses():
    tomllib = pytest.importorskip("tomllib")
    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert extras["thor"] == ["ai2thor==2.1.0"]


def _run(code: str, *extra_path: Path) -> str:
    path = os.pathsep.join(
        [*map(str, extra_path), str(REPO), str(REPO / "plugins"), os.environ.get("PYTHONPATH", "")]
    )
    env = {**os.environ, "PYTHONPATH": path}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1]


def test_without_entry_points_the_core_knows_only_symbolic():
    code = (
        "import importlib.metadata as m\n"
        "m.entry_points = lambda **kw: []  # no installed distribution declares anything\n"
        "from votabench.registry import backends\n"
        "print(backends.names())\n"
    )
    assert _run(code) == "['symbolic']"
    assert registry.backends.spec("symbolic") == "votabench.backends.symbolic:SymbolicBackend"


def _fixture_distribution(root: Path) -> Path:
    """An installed distribution (dist-info on sys.path) that declares the plugin's entry point."""
    info = root / "votabench_thor_fixture-0.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: votabench-thor-fixture\nVersion: 0.0\n")
    (info / "entry_points.txt").write_text(f"[votabench.backends]\nai2thor = {SPEC}\n")
    return root


def test_the_registry_finds_the_group_lazily(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(_fixture_distribution(tmp_path)))
    reg: Registry = Registry("backend", "votabench.backends")
    reg.register("symbolic", "votabench.backends.symbolic:SymbolicBackend")
    assert "ai2thor" in reg.names() and reg.spec("ai2thor") == SPEC
    assert reg.get("ai2thor") is AI2ThorBackend


def test_import_votabench_imports_no_plugin_and_the_registry_loads_it_on_demand(tmp_path):
    code = (
        "import json, sys\n"
        "import votabench, votabench.registry as r\n"
        "before = sorted(m for m in sys.modules if m.startswith(('votabench_thor', 'ai2thor')))\n"
        "names = r.backends.names()\n"
        "cls = r.backends.get('ai2thor')\n"
        "print(json.dumps({'before': before, 'names': names, 'cls': cls.__module__ + ':' + cls.__name__}))\n"
    )
    got = json.loads(_run(code, _fixture_distribution(tmp_path)))
    assert got["before"] == [] and "ai2thor" in got["names"] and "symbolic" in got["names"]
    assert got["cls"] == SPEC


def _installed_declares_it() -> bool:
    try:
        eps = md.distribution("votabench").entry_points
    except md.PackageNotFoundError:
        return False
    return any(ep.group == "votabench.backends" and ep.name == "ai2thor" for ep in eps)


@pytest.mark.skipif(
    not _installed_declares_it(),
    reason="the installed votabench predates the ai2thor entry point: reinstall (pip install -e .)",
)
def test_the_installed_distribution_registers_ai2thor():
    assert registry.backends.get("ai2thor") is AI2ThorBackend
    assert isinstance(
        registry.backends.create("ai2thor", rules="reference", observation="text"), AI2ThorBackend
    )
