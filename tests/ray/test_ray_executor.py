"""The Ray executor on a local Ray (``ray.init(num_cpus=2)``, one session for the module).

Records through Ray equal the local executor's (apart from timings); an actor killed mid-run loses no
episode and records none twice; a driver killed with SIGKILL leaves a run that ``--resume`` completes
(here with the local executor: resume works across executors); collection through Ray writes the rows
of a local collection.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="the [ray] extra is not installed")

from typer.testing import CliRunner  # noqa: E402

from votabench.cli.main import app  # noqa: E402
from votabench.runner import RunConfig, Runner  # noqa: E402
from votabench.runs.rundir import read_run  # noqa: E402

RUNNER_TESTS = Path(__file__).resolve().parents[1] / "runner"  # userpolicies (DieOn, SlowReplay)
HERE = Path(__file__).resolve().parent  # raypolicies
RAY_ARGS = ["--executor", "ray", "--ray-workers", "2", "--ray-cpus-per-worker", "0.5"]


@pytest.fixture(scope="module")
def ray_cluster():
    # The raylet (and so every actor, of this driver or of a driver in a subprocess) inherits this path.
    old = os.environ.get("PYTHONPATH", "")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(RUNNER_TESTS), str(HERE), old])
    sys.path[:0] = [str(RUNNER_TESTS), str(HERE)]
    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()
        os.environ["PYTHONPATH"] = old
        sys.path.remove(str(RUNNER_TESTS))
        sys.path.remove(str(HERE))


def comparable(rec) -> dict:
    """A record without what may differ between executors: wall times."""
    d = rec.model_dump()
    d.pop("timings")
    for s in d["steps"]:
        s.pop("policy_s", None)
    return d


def records(out: Path) -> dict[str, dict]:
    lines = (out / "episodes.jsonl").read_text().splitlines()
    ids = [json.loads(line)["episode_id"] for line in lines]
    assert len(ids) == len(set(ids)), "an episode was recorded twice"
    return {r.episode_id: comparable(r) for r in read_run(out).records}


def evaluate(out: Path, *args: str) -> None:
    r = CliRunner().invoke(app, ["eval", *args, "--out", str(out), "--no-progress"])
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize(
    "policy, select",
    [("expert", ["--types", "heat,clean", "--limit", "8"]), ("random", ["--types", "pick", "--limit", "6"])],
)
def test_records_through_ray_equal_the_local_ones(ray_cluster, tmp_path, policy, select):
    args = ["--policy", policy, "--split", "seen", "--lanes", "2", *select]
    evaluate(tmp_path / "local", *args)
    evaluate(tmp_path / "ray", *args, *RAY_ARGS)
    local, through_ray = records(tmp_path / "local"), records(tmp_path / "ray")
    assert through_ray == local and len(local) == int(select[-1])
    summary = {p: json.loads((tmp_path / p / "summary.json").read_text()) for p in ("local", "ray")}
    assert summary["ray"] == summary["local"]
    manifest = json.loads((tmp_path / "ray" / "manifest.json").read_text())
    stats = manifest["executor"]
    assert stats["executor"] == "ray" and stats["episodes"] == len(local)
    assert sum(w["episodes"] for w in stats["workers"].values()) == len(local)


def _actor_names() -> set[str]:
    from ray.util import list_named_actors

    return {a["name"] for a in list_named_actors(all_namespaces=True) if a["name"].startswith("votabench-")}


def test_a_killed_actor_is_replaced_and_every_episode_recorded_once(ray_cluster, tmp_path):
    cfg = dict(policy="userpolicies:SlowReplay", policy_args={"delay": 0.02}, split="seen", limit=24, lanes=2)
    before = _actor_names()
    killed: list[str] = []

    def kill_one(rec) -> None:
        if not killed:
            name = sorted(_actor_names() - before)[0]
            ray.kill(_get(name))  # mid-run: its calls in flight fail and go to another actor
            killed.append(name)

    ray_cfg = RunConfig(**cfg, executor="ray", ray_workers=2, ray_cpus_per_worker=0.5)
    res = Runner(ray_cfg, tmp_path / "ray", progress=False, on_record=kill_one).run()
    Runner(RunConfig(**cfg), tmp_path / "local", progress=False).run()
    assert killed and res.summary["complete"] and res.summary["n_infra_errors"] == 0
    assert records(tmp_path / "ray") == records(tmp_path / "local")
    assert json.loads((tmp_path / "ray" / "manifest.json").read_text())["executor"]["replaced_workers"] >= 1


def _get(name: str):
    from ray.util import list_named_actors

    ns = next(a["namespace"] for a in list_named_actors(all_namespaces=True) if a["name"] == name)
    return ray.get_actor(name, namespace=ns)


def test_an_episode_that_kills_two_actors_is_an_infra_error_the_others_finish(ray_cluster, tmp_path):
    from votabench.data import load_episodes

    ids = [e.id for e in load_episodes("seen")[:6]]
    cfg = RunConfig(
        policy="userpolicies:DieOn",
        policy_args={"episode": ids[2]},
        split="seen",
        episodes=ids,
        lanes=3,
        executor="ray",
        ray_workers=2,
        ray_cpus_per_worker=0.5,
    )
    res = Runner(cfg, tmp_path / "run", progress=False).run()
    recs = {r.episode_id: r for r in read_run(tmp_path / "run").records}
    assert set(recs) == set(ids)
    assert recs[ids[2]].error_kind == "infra" and "died" in (recs[ids[2]].error or "")
    assert all(recs[i].error is None for i in ids if i != ids[2]), [recs[i].error for i in ids]
    assert res.summary["n_infra_errors"] == 1 and not res.summary["complete"]


def test_a_driver_killed_with_sigkill_resumes_to_the_full_run(ray_cluster, tmp_path):
    out, n = tmp_path / "run", 40
    args = ["--policy", "userpolicies:SlowReplay", "--policy-arg", "delay=0.02", "--split", "seen"]
    args += ["--limit", str(n), "--lanes", "2"]
    cmd = [sys.executable, "-m", "votabench", "eval", *args, *RAY_ARGS, "--ray-address", ray_cluster]
    proc = subprocess.Popen(
        [*cmd, "--out", str(out), "--no-progress"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    f = out / "episodes.jsonl"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not (f.exists() and len(f.read_bytes().splitlines()) >= 4):
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    partial = len(f.read_bytes().splitlines())
    assert 4 <= partial < n
    evaluate(out, *args, "--resume")  # with the local executor
    evaluate(tmp_path / "local", *args)
    assert records(out) == records(tmp_path / "local")
    assert json.loads((out / "summary.json").read_text())["complete"] is True


def test_a_stopped_driver_drains_and_the_run_resumes(ray_cluster, tmp_path):
    cfg = dict(policy="userpolicies:SlowReplay", policy_args={"delay": 0.02}, split="seen", limit=20, lanes=2)
    ray_cfg = RunConfig(**cfg, executor="ray", ray_workers=2, ray_cpus_per_worker=0.5)
    runner = Runner(ray_cfg, tmp_path / "run", progress=False)
    runner.on_record = lambda rec: runner.stop()  # what Ctrl-C does: stop after the current step, drain
    res = runner.run()
    assert res.interrupted and 1 <= res.n_new < 20 and not res.summary["complete"]
    again = Runner(RunConfig(**cfg), tmp_path / "run", resume=True, progress=False).run()
    assert again.n_skipped == res.n_new and again.summary["complete"]
    Runner(RunConfig(**cfg), tmp_path / "local", progress=False).run()
    assert records(tmp_path / "run") == records(tmp_path / "local")


def test_collect_through_ray_writes_the_rows_of_a_local_collection(ray_cluster, tmp_path):
    base = ["collect", "--policy", "noisy-expert", "--judge", "oracle", "--split", "train", "--limit", "6"]
    for name, extra in (("local", []), ("ray", RAY_ARGS)):
        r = CliRunner().invoke(app, [*base, *extra, "--out", str(tmp_path / name)])
        assert r.exit_code == 0, r.output

    def rows(d: Path) -> dict[str, list[str]]:
        return {p.name: sorted(p.read_text().splitlines()) for p in sorted(d.glob("*.jsonl"))}

    local, through_ray = rows(tmp_path / "local"), rows(tmp_path / "ray")
    assert through_ray == local and any(local.values())
    log = [json.loads(x) for x in (tmp_path / "ray" / "collect" / "episodes.jsonl").read_text().splitlines()]
    assert len(log) == 6 and len({r["episode_id"] for r in log}) == 6


def test_every_replica_closes_its_policy_when_the_run_ends(ray_cluster, tmp_path):
    marker = tmp_path / "closed"
    cfg = RunConfig(
        policy="raypolicies:ClosingReplay",
        policy_args={"marker": str(marker)},
        split="seen",
        limit=8,
        lanes=2,
        executor="ray",
        ray_workers=2,
        ray_cpus_per_worker=0.5,
    )
    res = Runner(cfg, tmp_path / "run", progress=False).run()
    assert res.summary["n_episodes"] == 8
    closed = {p.suffix for p in tmp_path.glob("closed.*")}
    workers = json.loads((tmp_path / "run" / "manifest.json").read_text())["executor"]["workers"]
    assert len(closed) == len(workers) == 2 and f".{os.getpid()}" not in closed


def test_bad_ray_options_fail_in_one_line_before_a_folder_exists(tmp_path):
    out = tmp_path / "run"
    for bad in (["--executor", "spark"], ["--executor", "ray", "--ray-gpus-per-worker", "-1"]):
        r = CliRunner().invoke(app, ["eval", "--policy", "expert", "--limit", "1", *bad, "--out", str(out)])
        assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    with pytest.raises(Exception, match="does not take option"):  # checked on the driver, no actor started
        Runner(
            RunConfig(policy="expert", policy_args={"nope": 1}, limit=1, executor="ray"), out, progress=False
        ).run()
    assert not out.exists()


def test_the_address_check_lets_a_live_cluster_through(ray_cluster):
    from votabench.runner.ray_executor import check_ray_address

    check_ray_address(ray_cluster)  # the GCS answers the gRPC probe (a wrong one: test_ray_address.py)


def test_import_votabench_runner_does_not_import_ray():
    code = "import sys, votabench, votabench.runner, votabench.cli.main; print('ray' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
