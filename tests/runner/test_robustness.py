"""Misbehaving policies and backends still give a complete run, the bad episodes recorded with reasons."""

from __future__ import annotations

import time

import pytest
import userpolicies

from votabench.runner import RunConfig, Runner, coerce_outputs


def run(policy, n=30, lanes=4, **kw):
    cfg = RunConfig(policy=type(policy).__name__, split="seen", limit=n, lanes=lanes, **kw)
    r = Runner(cfg, None, progress=False, policy=policy)
    res = r.run()
    assert res.summary["complete"] and res.summary["n_episodes"] == n
    assert len({x.episode_id for x in r.records}) == n
    return r.records, res.summary


@pytest.fixture(scope="module")
def clean_replay():
    """Success per episode of the well-behaved replay, to compare the flaky runs with."""
    recs, _ = run(userpolicies.SlowReplay(0), lanes=4)
    return {r.episode_id: r.success for r in recs}


@pytest.mark.parametrize("lanes", [1, 4])
def test_a_policy_that_raises_on_every_7th_call(lanes, clean_replay):
    policy = userpolicies.RaiseEvery7th()
    recs, summary = run(policy, lanes=lanes)
    crashed = [r for r in recs if r.error]
    assert crashed and summary["n_crashed"] == len(crashed)
    for r in crashed:
        assert r.end_reason == "error" and not r.success
        n = int(r.error.split("call ")[1].split()[0])
        assert n % 7 == 0 and r.error == f"policy: RuntimeError: flaky policy: call {n} failed"
    # Every other episode ends exactly as with the well-behaved policy.
    assert {r.episode_id: r.success for r in recs if not r.error} == {
        k: v for k, v in clean_replay.items() if k not in {r.episode_id for r in crashed}
    }
    if lanes == 1:  # each raising call is one episode's failure
        assert len(crashed) == policy.calls // 7
    else:  # a raising batch is retried lane by lane: only a lane whose own call raised fails
        assert len(crashed) < policy.calls // 7


def test_a_policy_that_returns_garbage():
    recs, summary = run(userpolicies.Garbage(), n=12)
    assert summary["n_success"] == 0
    reasons = " | ".join(r.error or "" for r in recs) + " | ".join(
        s.policy_error or "" for r in recs for s in r.steps
    )
    assert "not a list" in reasons or "outputs for" in reasons
    for r in recs:
        assert r.error or r.first_step_invalid or r.n_invalid, r


def test_a_hanging_policy_call_times_out_and_the_run_goes_on(clean_replay):
    hang = userpolicies.HangOn(episode="")
    cfg = RunConfig(policy="hang", split="seen", limit=6, lanes=1, step_timeout=0.5)
    from votabench.data import load_episodes

    hang.episode = load_episodes("seen")[2].id
    t0 = time.monotonic()
    r = Runner(cfg, None, progress=False, policy=hang)
    res = r.run()
    hang.release.set()
    assert time.monotonic() - t0 < 30
    assert res.summary["n_episodes"] == 6
    timed_out = [x for x in r.records if x.end_reason == "timeout"]
    assert [x.episode_id for x in timed_out] == [hang.episode]
    assert "did not return within 0.5 s" in timed_out[0].error and len(timed_out[0].steps) == 2
    assert all(x.success == clean_replay[x.episode_id] for x in r.records if x not in timed_out)


def test_episode_timeout():
    cfg = RunConfig(policy="slow", split="seen", limit=2, lanes=2, episode_timeout=0.05)
    r = Runner(cfg, None, progress=False, policy=userpolicies.SlowReplay(delay=0.03))
    r.run()
    assert all(x.end_reason == "timeout" and "0.05 s limit" in x.error for x in r.records)


class ExplodingBackend:
    """The real symbolic backend, but ``step`` raises for one episode: a backend bug, isolated."""

    def __init__(self, bad):
        from votabench.backends.symbolic import SymbolicBackend

        self.inner, self.bad, self.current = SymbolicBackend(), bad, None
        self.name = "exploding"

    def reset(self, episode, seed=0):
        self.current = episode.id
        return self.inner.reset(episode, seed)

    def step(self, text):
        if self.current == self.bad:
            raise ZeroDivisionError("simulated backend bug")
        return self.inner.step(text)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_a_backend_exception_is_that_episodes_failure(monkeypatch):
    from votabench.data import load_episodes
    from votabench.registry import backends

    bad = load_episodes("seen")[1].id
    backends.register("exploding-test", lambda rules, observation: ExplodingBackend(bad))
    cfg = RunConfig(policy="replay", split="seen", limit=5, lanes=2, backend="exploding-test")
    r = Runner(cfg, None, progress=False)
    res = r.run()
    assert res.summary["n_episodes"] == 5 and res.summary["n_crashed"] == 1
    (crashed,) = [x for x in r.records if x.error]
    assert crashed.episode_id == bad and "ZeroDivisionError: simulated backend bug" in crashed.error


def test_coerce_outputs_contract():
    with pytest.raises(ValueError, match="2 outputs for 3 inputs"):
        coerce_outputs(["a", "b"], 3)
    with pytest.raises(ValueError, match="not a list"):
        coerce_outputs("find apple", 1)
    (out,) = coerce_outputs([3.5], 1)
    assert out.step == "" and "float" in out.error


def test_a_dying_worker_process_leaves_its_episodes_recorded_as_infra_errors():
    from votabench.data import load_episodes

    eps = load_episodes("seen")[:8]
    cfg = RunConfig(
        policy="userpolicies:DieOn",
        policy_args={"episode": eps[0].id},
        split="seen",
        limit=8,
        lanes=2,
        workers=2,
    )
    r = Runner(cfg, None, progress=False)
    res = r.run()
    assert res.summary["n_episodes"] == 8
    died = [x for x in r.records if x.error and "worker process" in x.error]
    assert eps[0].id in {x.episode_id for x in died}
    assert all("exited with code 3" in x.error for x in died)
    # Not the model's failures: retryable, so the run is not complete until a resume redid them.
    assert all(x.error_kind == "infra" and x.retryable for x in died)
    assert res.summary["n_infra_errors"] == len(died) and not res.summary["complete"]
    # The other worker's episodes ran normally.
    assert len(died) <= 4 and all(not x.error for x in r.records if x not in died)


def test_stop_then_resume(tmp_path):
    from votabench.data import load_episodes

    class StopAfter(userpolicies.SlowReplay):
        def __init__(self, runner_box, calls):
            super().__init__(0)
            self.box, self.calls = runner_box, calls

        def act(self, inputs):
            self.calls -= 1
            if self.calls == 0:
                self.box[0].stop()  # what Ctrl-C does
            return super().act(inputs)

    cfg = RunConfig(policy="replay", split="seen", limit=12, lanes=2)
    box = []
    r = Runner(cfg, tmp_path / "run", progress=False, policy=StopAfter(box, 60))
    box.append(r)
    res = r.run()
    assert res.interrupted and 0 < res.summary["n_episodes"] < 12 and not res.summary["complete"]
    again = Runner(cfg, tmp_path / "run", resume=True, progress=False).run()
    assert again.n_skipped == res.summary["n_episodes"] and again.summary["complete"]
    ids = [line.split('"episode_id":"')[1].split('"')[0] for line in (tmp_path / "run/episodes.jsonl").open()]
    assert sorted(ids) == sorted(e.id for e in load_episodes("seen")[:12])


def test_image_observations_reach_the_policy():
    userpolicies.SeesImages.seen.clear()
    cfg = RunConfig(policy="x", split="unseen", limit=3, observation="both")
    Runner(cfg, None, progress=False, policy=userpolicies.SeesImages()).run()
    sizes = {s for s, _ in userpolicies.SeesImages.seen}
    assert len(userpolicies.SeesImages.seen) == 3 and len(sizes) == 1 and min(next(iter(sizes))) > 32
    assert all(text for _, text in userpolicies.SeesImages.seen)
