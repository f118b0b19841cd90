"""``votabench data ...`` as a user runs it: real subprocesses of the installed console entry point."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path


def _run(args: list[str], home: Path, **env: str) -> subprocess.CompletedProcess[str]:
    e = {k: v for k, v in os.environ.items() if k not in ("VOTABENCH_SOURCE", "VOTABENCH_BASE_URL")}
    e.update(VOTABENCH_HOME=str(home), COLUMNS="200", NO_COLOR="1", **env)
    return subprocess.run(
        [sys.executable, "-m", "votabench", "data", *args], env=e, capture_output=True, text=True, timeout=120
    )


def test_status_without_data_says_what_to_run(tmp_path):
    r = _run(["status"], tmp_path)
    assert r.returncode == 1
    assert "not built" in r.stdout and "votabench data download" in r.stdout
    assert "0/243" in r.stdout


def test_build_without_source_names_the_commands(tmp_path):
    r = _run(["build"], tmp_path)
    assert r.returncode == 2
    assert "votabench data download" in r.stderr and "--source DIR" in r.stderr
    assert "Traceback" not in r.stderr


def test_build_then_status_verbose_lists_the_anomalies(tmp_path, upstream_dir):
    r = _run(["build", "--source", str(upstream_dir)], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "seen 549, unseen 646" in r.stdout

    r = _run(["status", "--verbose"], tmp_path, VOTABENCH_SOURCE=str(upstream_dir))
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "current" in out and "243/243" in out  # the source copy is present and verified
    assert "72 (4.00)" in out and "126 (15.48)" in out  # the per-type table
    assert "truncated-instruction" in out and "trial_T20190908_175253_104175#1" in out and "'Put a'" in out
    assert out.count("plan-exceeds-step-limit") == 12

    r = _run(["status", "--json"], tmp_path)
    st = json.loads(r.stdout)
    assert st["built"]["current"] and st["built"]["meta"]["counts"]["seen"] == 549
    assert st["source"] is None and st["download"]["verified"] == 0

    r = _run(["build", "--source", str(upstream_dir)], tmp_path)
    assert "is current" in r.stdout  # no needless rebuild
    r = _run(["build", "--force"], tmp_path, VOTABENCH_SOURCE=str(upstream_dir))  # the env var does the same
    assert r.returncode == 0 and "seen 549, unseen 646" in r.stdout
    assert json.loads((tmp_path / "built" / "build.json").read_text())["source"] == str(
        upstream_dir.resolve()
    )


def test_build_from_a_corrupt_copy_is_a_clear_error(tmp_path, upstream_dir):
    src = tmp_path / "src"
    for f in upstream_dir.rglob("*.json"):
        p = src / f.relative_to(upstream_dir)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.symlink_to(f)
    bad = src / "alfred/gen/layouts/FloorPlan5-objects.json"
    bad.unlink()
    bad.write_text('["Apple", "Bre')
    r = _run(["build", "--source", str(src)], tmp_path / "home")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "FloorPlan5-objects.json" in r.stderr and "not valid JSON" in r.stderr


def test_download_via_the_cli_from_loopback(tmp_path, http_upstream):
    r = _run(["download", "--no-build", "--retries", "0"], tmp_path, VOTABENCH_BASE_URL=http_upstream.url)
    assert r.returncode == 0, r.stderr
    assert "243 downloaded" in r.stdout
    r = _run(["status"], tmp_path)
    assert "243/243" in r.stdout and r.returncode == 1  # downloaded but not built yet
    assert "Next: `votabench data build`" in r.stdout


def test_download_404_via_the_cli(tmp_path, http_upstream):
    http_upstream.faults.missing.add("alfred/data/splits/dec14.json")
    r = _run(["download", "--base-url", http_upstream.url], tmp_path)
    assert r.returncode == 2
    assert "alfred/data/splits/dec14.json" in r.stderr and "HTTP 404" in r.stderr
    assert "Traceback" not in r.stderr


def _imported_modules(statement: str) -> set[str]:
    """Modules loaded by ``statement`` in a fresh interpreter: the ``-X importtime`` list, plus
    ``sys.modules`` at the end (importtime misses modules loaded through ``importlib.import_module``)."""
    code = f"{statement}; import sys; print(chr(10).join(sys.modules))"
    r = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr[-2000:]
    timed = {
        line.rsplit("|", 1)[-1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")
    }
    return timed | set(r.stdout.split())


HEAVY = ("torch", "transformers", "aiohttp", "httpx", "ray")  # ray: only inside votabench.runner.ray_executor


def test_import_votabench_imports_no_ml_framework():
    imported = _imported_modules("import votabench, votabench.data")
    assert "votabench" in imported and "votabench.data.load" in imported
    assert not {m for m in imported if m.split(".")[0] in HEAVY}


def test_the_cli_with_every_command_registered_imports_no_ml_framework():
    imported = _imported_modules("import votabench.cli.main")
    assert "votabench.cli.data" in imported
    assert not {m for m in imported if m.split(".")[0] in HEAVY}
