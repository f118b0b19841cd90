"""Build the benchmark's episode and scene files, and the ICL prompt's example plans, from verified
upstream files.

The built files carry ``FORMAT_VERSION`` and the digest of the pinned sources, so a build made by an
older votabench or from other sources is detected as stale and rebuilt.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

from votabench.data.models import (
    TYPE_LABELS,
    UNSEEN_SCENES,
    Episode,
    GoalParams,
    ReceptacleInstance,
    Scene,
    Split,
    room_type,
)
from votabench.data.sources import (
    LAYOUT_DIR,
    RESOURCE_FILES,
    SPLITS_FILE,
    SourceFile,
    layout_scenes,
    sha256_file,
    source_files,
    sources_digest,
)
from votabench.errors import DataIntegrityError
from votabench.io import atomic_write_text
from votabench.vocab import MAX_OUTPUTS
from votabench.world.facts import natural_word

# 2: build.json carries per-type stats and typed anomaly details; 3: icl-examples.json (the ICL prompt's
# example plans) is built beside the episodes.
FORMAT_VERSION = 3
ICL_EXAMPLES_FILE = "icl-examples.json"
EXCLUDED_TASK_TYPE = "pick_two_obj_and_place"
DEC14_KEYS: dict[Split, str] = {"seen": "valid_seen", "unseen": "valid_unseen", "train": "train"}


@dataclass
class Anomaly:
    """Something odd in the upstream data, reported (never silently fixed)."""

    kind: str
    where: str
    detail: str


@dataclass
class BuildReport:
    counts: dict[str, int] = field(default_factory=dict)
    anomalies: list[Anomaly] = field(default_factory=list)


# --------------------------------------------------------------------------------------------------
# Verification and parsing of the raw files


def verify_sources(source: Path, files: Iterable[SourceFile] | None = None) -> None:
    """Check that every pinned file exists under ``source`` with the pinned hash.

    The error names the files (up to a few) and, for a file with other bytes, says what is wrong
    with it where that is visible (empty, not JSON, cut off), since "hash differs" alone helps no one.
    """
    source = Path(source)
    if not source.is_dir():
        raise DataIntegrityError(
            f"upstream copy {source} is not a folder. Point --source (or VOTABENCH_SOURCE) at a folder "
            "with the pinned files under their repository paths, or run `votabench data download`."
        )
    missing: list[str] = []
    wrong: list[str] = []
    for f in files if files is not None else source_files():
        p = source / f.path
        if not p.is_file():
            missing.append(f.path)
        elif (digest := sha256_file(p)) != f.sha256:
            wrong.append(f"{p}: expected sha256 {f.sha256}, got {digest}{_diagnose(p)}")
    if missing or wrong:
        parts = []
        if missing:
            shown = ", ".join(missing[:3]) + (", ..." if len(missing) > 3 else "")
            parts.append(f"{len(missing)} pinned file(s) missing ({shown})")
        if wrong:
            parts.append(f"{len(wrong)} file(s) differ from the pinned commit: " + "; ".join(wrong[:3]))
        raise DataIntegrityError(
            f"upstream copy at {source} is not usable: "
            + "; ".join(parts)
            + ". Run `votabench data download` or point --source at a complete, unmodified copy."
        )


def _diagnose(p: Path) -> str:
    size = p.stat().st_size
    if size == 0:
        return " (the file is empty)"
    if p.suffix == ".json":
        try:
            json.loads(p.read_bytes())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            return f" ({size} bytes, not valid JSON: {e}; truncated or damaged?)"
    return f" ({size} bytes)"


def _read_json(path: Path, expected: str) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataIntegrityError(f"{path}: file is missing (expected {expected})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataIntegrityError(f"{path}: not valid JSON ({e}); expected {expected}") from None


def _expect(cond: bool, path: Path, what: str) -> None:
    if not cond:
        raise DataIntegrityError(f"{path}: malformed, expected {what}")


def parse_task_folder(folder: str) -> tuple[str, GoalParams, int]:
    """``pick_heat_then_place_in_recep-PotatoSliced-None-SinkBasin-13`` -> (type, goal, scene)."""
    parts = folder.split("-")
    if len(parts) != 5 or not parts[4].isdigit():
        raise ValueError(f"task folder {folder!r} is not <type>-<Object>-<MRecep>-<Parent>-<scene>")
    task_type, obj, mrecep, parent, scene = parts
    sliced = obj.endswith("Sliced")
    base = obj.removesuffix("Sliced")
    none = None if mrecep == "None" else mrecep
    if task_type == "look_at_obj_in_light":
        goal = GoalParams(object=base, sliced=sliced, mrecep=none, parent=None, toggle=parent)
    else:
        goal = GoalParams(
            object=base, sliced=sliced, mrecep=none, parent=None if parent == "None" else parent
        )
    return task_type, goal, int(scene)


def _load_resource(path: Path) -> dict[str, list[dict[str, Any]]]:
    """Resource entries grouped per trial, in file order (entry k is annotation ``repeat_idx`` k)."""
    data = _read_json(path, "a list of objects with 'task id', 'task description' and 'NL steps'")
    _expect(isinstance(data, list), path, "a JSON list of entries")
    by_trial: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for i, e in enumerate(data):
        ok = (
            isinstance(e, dict)
            and isinstance(e.get("task id"), str)
            and isinstance(e.get("task description"), str)
            and isinstance(e.get("NL steps"), list)
            and all(isinstance(s, str) for s in e["NL steps"])
        )
        _expect(
            ok, path, f"entry {i} to have 'task id' (str), 'task description' (str), 'NL steps' (list of str)"
        )
        by_trial[e["task id"]].append(e)
    return by_trial


def _parse_scene(source: Path, n: int) -> Scene:
    obj_path = source / LAYOUT_DIR / f"FloorPlan{n}-objects.json"
    rec_path = source / LAYOUT_DIR / f"FloorPlan{n}-openable.json"
    objs = _read_json(obj_path, "a list of AI2-THOR object type names")
    _expect(isinstance(objs, list) and all(isinstance(o, str) for o in objs), obj_path, "a list of strings")
    recs = _read_json(rec_path, "an object mapping receptacle ids to [x, z, rotation, horizon]")
    _expect(isinstance(recs, dict), rec_path, "an object mapping ids to poses")
    instances = []
    for rid, pose in sorted(recs.items()):
        ok = isinstance(pose, list) and len(pose) == 4 and all(isinstance(v, (int, float)) for v in pose)
        _expect(ok, rec_path, f"{rid!r} to map to [x, z, rotation, horizon] numbers")
        parts = rid.split("|")
        _expect(len(parts) in (4, 5), rec_path, f"{rid!r} to be an AI2-THOR id with 4 or 5 '|' parts")
        rtype = parts[-1] if len(parts) == 5 else parts[0]
        instances.append(
            ReceptacleInstance(rid, rtype, float(pose[0]), float(pose[1]), float(pose[2]), float(pose[3]))
        )
    return Scene(
        number=n,
        room_type=room_type(n),
        seen=n not in UNSEEN_SCENES,
        object_types=tuple(sorted(set(objs))),
        receptacles=tuple(instances),
    )


# --------------------------------------------------------------------------------------------------
# Template instructions for train episodes (upstream has no human text for them)

# Receptacles one puts things *in*; everything else (tables, counters, shelves, beds) takes "on".
_IN_RECEPTACLES = frozenset(
    {
        "Fridge", "Microwave", "Cabinet", "Drawer", "SinkBasin", "BathtubBasin", "Box", "Bowl", "Cup",
        "Mug", "Pot", "Pan", "GarbageCan", "Safe", "Toilet", "LaundryHamper", "Cart",
    }
)  # fmt: skip
_TEMPLATES: dict[str, tuple[str, ...]] = {
    "look_at_obj_in_light": (
        "Examine the {obj} under the light of the {toggle}.",
        "Look at a {obj} by the {toggle}'s light.",
    ),
    "pick_and_place_simple": ("Put the {obj} {prep} the {parent}.", "Move a {obj} to the {parent}."),
    "pick_and_place_with_movable_recep": (
        "Put the {obj} in a {mrecep} and set the {mrecep} {prep} the {parent}.",
        "Place a {mrecep} holding the {obj} {prep} the {parent}.",
    ),
    "pick_clean_then_place_in_recep": (
        "Rinse the {obj} and put it {prep} the {parent}.",
        "Put a clean {obj} {prep} the {parent}.",
    ),
    "pick_heat_then_place_in_recep": (
        "Heat the {obj} and put it {prep} the {parent}.",
        "Put a warmed {obj} {prep} the {parent}.",
    ),
    "pick_cool_then_place_in_recep": (
        "Chill the {obj} and put it {prep} the {parent}.",
        "Put a cold {obj} {prep} the {parent}.",
    ),
}


def template_instruction(task_type: str, goal: GoalParams, repeat_idx: int) -> str:
    """A plain instruction from the goal parameters (train episodes have no human text upstream)."""
    templates = _TEMPLATES[task_type]
    obj = ("slice of " if goal.sliced else "") + natural_word(goal.object)
    words = {
        k: natural_word(v)
        for k, v in (("parent", goal.parent), ("mrecep", goal.mrecep), ("toggle", goal.toggle))
        if v
    }
    prep = "in" if goal.parent in _IN_RECEPTACLES else "on"
    return templates[repeat_idx % len(templates)].format(obj=obj, prep=prep, **words)


def with_template_goal(episode: Episode) -> Episode:
    """``episode`` with the template wording of its goal as its instruction, the wording a train episode of
    the same goal and annotation index is built with (:func:`template_instruction`); the goal is unchanged."""
    text = template_instruction(episode.task_type, episode.goal, episode.repeat_idx)
    return replace(episode, instruction=text, instruction_source="template")


_TRAILING_FUNCTION_WORDS = {"a", "an", "the", "to", "into", "onto", "of", "and", "with"}


def _looks_truncated(text: str) -> bool:
    words = text.strip().rstrip(".").split()
    return len(words) <= 2 or words[-1].lower() in _TRAILING_FUNCTION_WORDS


# --------------------------------------------------------------------------------------------------
# The build


def build_episodes(source: Path, report: BuildReport) -> dict[str, list[Episode]]:
    splits_path = source / SPLITS_FILE
    dec14 = _read_json(splits_path, "an object with lists 'train', 'valid_seen', 'valid_unseen'")
    _expect(
        isinstance(dec14, dict) and all(isinstance(dec14.get(k), list) for k in DEC14_KEYS.values()),
        splits_path,
        "lists under 'train', 'valid_seen' and 'valid_unseen'",
    )
    resources = {split: _load_resource(source / p) for split, p in RESOURCE_FILES.items()}
    out: dict[str, list[Episode]] = {}
    for split, key in DEC14_KEYS.items():
        episodes: list[Episode] = []
        seen_ids: set[str] = set()
        for i, entry in enumerate(dec14[key]):
            ok = (
                isinstance(entry, dict)
                and isinstance(entry.get("task"), str)
                and isinstance(entry.get("repeat_idx"), int)
            )
            _expect(ok, splits_path, f"{key}[{i}] to have 'task' (str) and 'repeat_idx' (int)")
            task, r = entry["task"], entry["repeat_idx"]
            if EXCLUDED_TASK_TYPE in task:
                continue
            folder, _, trial_id = task.partition("/")
            try:
                task_type, goal, scene = parse_task_folder(folder)
            except ValueError as e:
                raise DataIntegrityError(f"{splits_path}: {key}[{i}]: {e}") from None
            if task_type not in TYPE_LABELS:
                raise DataIntegrityError(f"{splits_path}: {key}[{i}]: unknown task type {task_type!r}")
            eid = f"{trial_id}#{r}"
            if eid in seen_ids:
                report.anomalies.append(
                    Anomaly("duplicate-episode", f"{split}:{eid}", "listed twice in dec14; kept once")
                )
                continue
            seen_ids.add(eid)
            steps: tuple[str, ...] = ()
            plan: tuple[str, ...] = ()
            source_kind: Literal["human", "template"]
            if split in resources:
                entries = resources[split].get(trial_id)
                if not entries or r >= len(entries):
                    raise DataIntegrityError(
                        f"{source / RESOURCE_FILES[split]}: expected an entry {r} for trial {trial_id} "
                        f"(dec14 {key}[{i}]), found {len(entries or [])}"
                    )
                res = entries[r]
                instruction, source_kind = res["task description"], "human"
                plan = tuple(s for s in res["NL steps"] if s.strip().lower() != "done")
                steps = tuple(res.get("step description") or ())
                if not instruction.strip():
                    raise DataIntegrityError(f"{source / RESOURCE_FILES[split]}: empty instruction for {eid}")
                if not plan:
                    raise DataIntegrityError(f"{source / RESOURCE_FILES[split]}: empty expert plan for {eid}")
                if _looks_truncated(instruction):
                    report.anomalies.append(
                        Anomaly(
                            "truncated-instruction",
                            f"{split}:{eid}",
                            f"{instruction!r} ({TYPE_LABELS[task_type]})",
                        )
                    )
                if any(not st.strip() for st in plan):
                    raise DataIntegrityError(
                        f"{source / RESOURCE_FILES[split]}: {eid}: expected non-empty 'NL steps' strings"
                    )
                if len(plan) > MAX_OUTPUTS:
                    report.anomalies.append(
                        Anomaly(
                            "plan-exceeds-step-limit",
                            f"{split}:{eid}",
                            f"{len(plan)} steps > {MAX_OUTPUTS} ({TYPE_LABELS[task_type]})",
                        )
                    )
                elif len(plan) == MAX_OUTPUTS:  # solvable only if no output is wasted (done counts too)
                    report.anomalies.append(
                        Anomaly(
                            "plan-at-step-limit",
                            f"{split}:{eid}",
                            f"{len(plan)} steps = {MAX_OUTPUTS} ({TYPE_LABELS[task_type]})",
                        )
                    )
            else:
                instruction, source_kind = template_instruction(task_type, goal, r), "template"
            episodes.append(
                Episode(
                    id=eid,
                    split=split,
                    task_type=task_type,
                    type_label=TYPE_LABELS[task_type],
                    scene=scene,
                    room_type=room_type(scene),
                    goal=goal,
                    instruction=instruction,
                    instruction_source=source_kind,
                    expert_plan=plan,
                    expert_length=len(plan) if plan else None,
                    trial_id=trial_id,
                    repeat_idx=r,
                    task=task,
                    step_descriptions=steps,
                )
            )
        out[split] = episodes
        report.counts[split] = len(episodes)
    return out


def build_scenes(source: Path, report: BuildReport) -> list[Scene]:
    scenes = [_parse_scene(source, n) for n in layout_scenes()]
    for s in scenes:
        for r in s.receptacles:
            parts = r.id.split("|")
            if len(parts) == 5 and not r.type.startswith(parts[0]):
                report.anomalies.append(
                    Anomaly("odd-basin-id", f"FloorPlan{s.number}", f"{r.id}: a {r.type} inside a {parts[0]}")
                )
    report.counts["scenes"] = len(scenes)
    return scenes


def split_stats(episodes: list[Episode]) -> dict[str, dict[str, float | int | None]]:
    """Per type label (paper column order): episode count and mean L* (None without expert plans)."""
    out: dict[str, dict[str, float | int | None]] = {}
    for label in TYPE_LABELS.values():
        eps = [e for e in episodes if e.type_label == label]
        lengths = [e.expert_length for e in eps if e.expert_length is not None]
        out[label] = {
            "episodes": len(eps),
            "mean_expert_length": sum(lengths) / len(lengths) if lengths else None,
        }
    return out


def build(source: Path, out: Path, *, verify: bool = True) -> BuildReport:
    """Verify ``source``, then write ``episodes-<split>.json``, ``scenes.json``, ``icl-examples.json``
    and ``build.json``."""
    from votabench._version import __version__
    from votabench.data.examples import ICL_SEED, plan_icl_examples  # the simulator, only when building

    source = Path(source)
    if verify:
        verify_sources(source)
    report = BuildReport()
    episodes = build_episodes(source, report)
    scenes = build_scenes(source, report)
    header = {"format_version": FORMAT_VERSION, "sources_digest": sources_digest()}
    for split, eps in episodes.items():
        atomic_write_text(
            out / f"episodes-{split}.json", json.dumps({**header, "episodes": [e.to_dict() for e in eps]})
        )
    atomic_write_text(out / "scenes.json", json.dumps({**header, "scenes": [s.to_dict() for s in scenes]}))
    examples = plan_icl_examples(episodes["train"], {s.number: s for s in scenes})
    atomic_write_text(
        out / ICL_EXAMPLES_FILE,
        json.dumps({**header, "seed": ICL_SEED, "examples": [x.to_dict() for x in examples]}, indent=1),
    )
    meta = {
        **header,
        "votabench_version": __version__,
        "built_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "source": str(source.resolve()),
        "counts": report.counts,
        "per_type": {split: split_stats(eps) for split, eps in episodes.items()},
        "anomalies": [asdict(a) for a in report.anomalies],
    }
    # build.json last: its presence marks a complete build.
    atomic_write_text(out / "build.json", json.dumps(meta, indent=1))
    return report
