"""The acceptance checks of the collector, on a collection made by the real CLI."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import pytest
from ts_helpers import LIMIT, read_jsonl

from votabench.backends.symbolic import SymbolicBackend
from votabench.data import get_episode
from votabench.loop.session import EpisodeSession
from votabench.policies.parsing import parse_response
from votabench.policies.prompts import build_prompt
from votabench.runs.training_data import check_row, message_text


def records(out: Path) -> list[dict]:
    return read_jsonl(out / "collect" / "episodes.jsonl")


def by_step(rows: list[dict]) -> dict[tuple[str, int], list[dict]]:
    d: dict[tuple[str, int], list[dict]] = defaultdict(list)
    for r in rows:
        d[(r["episode_id"], r["step"])].append(r)
    return d


def split_state(answer: str) -> tuple[str, str]:
    cur, sep, nxt = answer.partition("\nNext State: ")
    assert sep and cur.startswith("Current State: "), answer
    return cur[len("Current State: ") :], nxt


def test_writes_all_files_and_a_summary(collection: Path) -> None:
    recs = records(collection)
    assert len(recs) == LIMIT
    assert len({r["episode_id"] for r in recs}) == LIMIT
    for name in ("sft.jsonl", "action_pairs.jsonl", "state_pairs.jsonl"):
        rows = read_jsonl(collection / name)
        assert rows, f"{name} is empty"
        for row in rows:
            check_row(row, collection)  # the trainer's own validator
    summary = json.loads((collection / "collect" / "summary.json").read_text())
    assert summary["n_episodes"] == LIMIT
    assert summary["success_rate"] >= 0.8  # the noisy expert finds most paths
    assert summary["judge_calls"] > 0 and summary["nodes"] >= summary["n_success"]
    assert set(summary["time_s"]) == {"search", "env", "policy", "judge", "other"}
    stdout = (collection.parent / "stdout.txt").read_text()
    assert "search success rate" in stdout and "action pairs" in stdout


def test_every_chosen_path_replays_to_success(collection: Path) -> None:
    sft = by_step(read_jsonl(collection / "sft.jsonl"))
    solved = [r for r in records(collection) if r["status"] == "success"]
    assert solved
    for rec in solved:
        ep = get_episode(rec["episode_id"], "train")
        path = rec["path"]
        assert path[-1] == "done" and len(path) <= 25
        # The SFT rows are the path, step by step, and their answers parse back to it.
        words = SymbolicBackend(observation="text").reset(ep, 0).object_words
        for t, step in enumerate(path):
            (row,) = sft[(ep.id, t)]
            assert parse_response(message_text(row["messages"][-1:]), words).step == step
        session = EpisodeSession(SymbolicBackend(observation="text"), ep, seed=0)
        session.reset()
        for step in path:
            session.step(step)
        assert session.finished and session.success, (ep.id, path)


def _node_backend(ep_id: str, prefix: list[str]) -> SymbolicBackend:
    ep = get_episode(ep_id, "train")
    b = SymbolicBackend(observation="text")
    b.reset(ep, 0)
    for s in prefix:
        b.step(s)
    return b


def test_rejected_share_the_node_and_state_texts_are_describe(collection: Path) -> None:
    paths = {r["episode_id"]: r["path"] for r in records(collection) if r["status"] == "success"}
    sft = by_step(read_jsonl(collection / "sft.jsonl"))
    actions = read_jsonl(collection / "action_pairs.jsonl")
    states = read_jsonl(collection / "state_pairs.jsonl")
    assert actions and states

    for row in actions:
        path = paths[row["episode_id"]]
        t = row["step"]
        (sft_row,) = sft[(row["episode_id"], t)]
        # Same node: same prompt (goal, the path's history to step t) and node id as the chosen step.
        assert row["prompt"] == sft_row["messages"][:-1]
        assert row["node"] == sft_row["node"]
        assert row["chosen_step"] == path[t]
        assert message_text(row["chosen"]) != message_text(row["rejected"])
        assert row["rejected_step"] != row["chosen_step"]
        # Executing the rejected step from the replayed node reproduces its recorded outcome.
        if "done" not in row["rejected_step"]:
            b = _node_backend(row["episode_id"], path[:t])
            assert b.step(row["rejected_step"]).success == row["rejected_executed"]

    for row in states:
        path = paths[row["episode_id"]]
        t = row["step"]
        chosen_cur, chosen_next = split_state(message_text(row["chosen"]))
        rej_cur, rej_next = split_state(message_text(row["rejected"]))
        assert chosen_cur == rej_cur and chosen_next != rej_next
        b = _node_backend(row["episode_id"], path[:t])
        assert b.describe() == chosen_cur
        snap = b.snapshot()
        b.step(path[t])
        assert b.describe() == chosen_next
        b.restore(snap)
        b.step(row["rejected_step"])
        assert b.describe() == rej_next
        assert f"### Step: {path[t]}" in message_text(row["prompt"])


def test_sft_prompt_is_the_planner_prompt(collection: Path) -> None:
    row = read_jsonl(collection / "sft.jsonl")[3]
    path = next(r["path"] for r in records(collection) if r["episode_id"] == row["episode_id"])
    ep = get_episode(row["episode_id"], "train")
    b = SymbolicBackend(observation="text")
    obs = b.reset(ep, 0)
    from votabench.loop.session import step_feedback
    from votabench.policies.base import HistoryItem

    hist: list[HistoryItem] = []
    for s in path[: row["step"]]:  # the feedback the tree search recorded: the session's rule
        r = b.step(s)
        prev = hist[-1].feedback if hist else None
        hist.append(
            HistoryItem(step=s, feedback=step_feedback(r, raised=r.raised, previous=prev, rules=b.rules))
        )
        obs = r.observation
    # The default text observation: the text-world SFT prompt, with the observation text of the node.
    expected = build_prompt("sft", ep.instruction, hist, obs.object_words, visible=obs.visible_text)
    assert message_text(row["messages"][:-1]) == expected
    assert f"### Observation: {obs.visible_text}" in expected
    # Its answer format has no reasoning line, and neither have the rows' answers.
    assert message_text(row["messages"][-1:]).startswith("Action: ")


def test_llamafactory_export(collection: Path) -> None:
    info = json.loads((collection / "dataset_info.json").read_text())
    assert info["votabench_action_dpo"]["ranking"] is True
    assert info["votabench_sft"]["ranking"] is False
    lf = json.loads((collection / info["votabench_action_dpo"]["file_name"]).read_text())
    ours = read_jsonl(collection / "action_pairs.jsonl")
    assert len(lf) == len(ours)
    first = lf[0]
    assert first["conversations"][-1]["from"] == "human"
    assert first["chosen"]["from"] == "gpt" and first["chosen"]["value"] == message_text(ours[0]["chosen"])
    assert first["rejected"]["value"] == message_text(ours[0]["rejected"])
    sft = json.loads((collection / "lf_sft.json").read_text())
    assert [m["from"] for m in sft[0]["conversations"]] == ["human", "gpt"]


@pytest.mark.parametrize("bad", ["--k=0", "--tau=7", "--max-depth=30", "--rejected-from=some"])
def test_bad_options_fail_clearly(tmp_path: Path, bad: str) -> None:
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "votabench", "collect", "--limit", "1", "--out", str(tmp_path / "o"), bad],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode != 0
    assert "tree-search option" in r.stderr and "Traceback" not in r.stderr


def test_episode_and_type_selection(tmp_path: Path) -> None:
    from ts_helpers import run_collect

    from votabench.data import load_episodes

    heat = load_episodes("seen", types=["Heat & Place"])[:3]
    out = tmp_path / "out"
    # eval's spelling: --episodes, comma-separated; the old --episode still works (hidden alias).
    run_collect(out, "--split", "seen", "--episodes", f"{heat[0].id},{heat[1].id}", "--episode", heat[2].id)
    recs = records(out)
    assert [r["episode_id"] for r in recs] == [e.id for e in heat]
    assert json.loads((out / "collect" / "manifest.json").read_text())["config"]["split"] == "seen"
    out2 = tmp_path / "out2"
    run_collect(out2, "--split", "seen", "--types", "cool,Heat & Place", limit=6)
    assert {r["task_type"] for r in records(out2)} <= {
        "pick_cool_then_place_in_recep",
        "pick_heat_then_place_in_recep",
    }
    first6 = [e for e in load_episodes("seen") if e.type_label in ("Cool & Place", "Heat & Place")][:6]
    assert [r["episode_id"] for r in records(out2)] == [e.id for e in first6]


def test_collect_rejects_an_unknown_type_like_eval(tmp_path: Path) -> None:
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "votabench", "collect", "--types", "juggle", "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "unknown task type 'juggle'" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()
