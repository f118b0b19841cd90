"""Error analysis of failed episodes: dependency / affordance / inefficient / other (the paper's table).

The paper (D²PO, appendix "Error Analysis") had an LLM compare failed trajectories with expert ones and
sort their errors into three kinds, plus "Others"; one trajectory may show several kinds. We classify
deterministically, from the run records alone (step text, message/feedback, success) and the object
facts, so the analysis works on runs of any backend:

* **dependency**: a step whose preconditions were unmet — pick up before find, pick up with a full hand,
  put down with an empty hand, open / toggle / slice something not in reach, put into a closed container,
  turn a microwave on with its door open.
* **affordance**: existence (an object the scene does not have: ``Cannot find X``) or action (a skill
  the object does not afford: pick up a fridge, open an apple, slice a mug, put into a non-receptacle or a
  receptacle the object does not fit; a verb that is not one of the 8 skills).
* **inefficient**: redundant steps — a successful step repeated with no state change in between, an
  immediately undone step (open then close, pick up then put down in place, lamp on then off), a failing
  step repeated verbatim with nothing changed in between, toggling/opening/closing something already in
  that state, and an episode that hit the 25-output limit without ``done``.
* **other**: invalid (unparsable) outputs, crashes, unrecognised failure messages, and failed episodes
  whose every step succeeded (``done`` before the goal, or the wrong object placed).

The messages are the reference evaluator's exact strings (docs/semantics.md); step-level rules use a
small tracker of what the successful steps did (where the agent went, what it holds, what it opened).
The tracker cannot see the initial state, so e.g. a lamp that was already on reads as "already on"
(inefficient) only when the agent stands at the lamp. The rules are heuristics, documented in
docs/metrics.md; the table counts *failed episodes showing each kind*, as the paper's does.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import Any

from votabench.answer import split_step
from votabench.data.models import LABEL_ORDER
from votabench.runs.records import EpisodeRecord
from votabench.scoring.metrics import as_record, is_done_step, is_invalid_step, type_label
from votabench.vocab import MAX_OUTPUTS, SKILLS
from votabench.world.facts import ithor_name

DEPENDENCY = "dependency"
AFFORDANCE = "affordance"
INEFFICIENT = "inefficient"
OTHER = "other"
CATEGORIES: tuple[str, ...] = (DEPENDENCY, AFFORDANCE, INEFFICIENT, OTHER)
CATEGORY_TITLES = {
    DEPENDENCY: "Dependency Error",
    AFFORDANCE: "Affordance Error",
    INEFFICIENT: "Inefficient Error",
    OTHER: "Others",
}
# A step record may carry the symbolic backend's own failure category (``StepResult.category``).
_BACKEND_CATEGORY = {
    "unknown_object": AFFORDANCE,
    "affordance": AFFORDANCE,
    "dependency": DEPENDENCY,
    "redundant": INEFFICIENT,
}

# Skill prefixes (SKILLS) in the evaluator's dispatch order (docs/semantics.md §2); all but find change state.
_STATE_CHANGING = frozenset({*SKILLS, "drop"} - {"find"})
_LAMPS = frozenset({"DeskLamp", "FloorLamp"})
# Places that AI2-THOR treats as one spot: a sink, its basin and its faucet; likewise the bathtub.
_PLACE_GROUP = {"SinkBasin": "Sink", "Faucet": "Sink", "BathtubBasin": "Bathtub"}


# ------------------------------------------------------------------------------------------- facts
@dataclass(frozen=True)
class AffordanceFacts:
    """Which object types afford which skills; :func:`default_facts` fills it from the world's facts."""

    pickupable: frozenset[str]
    openable: frozenset[str]
    toggleable: frozenset[str]
    sliceable: frozenset[str]
    receptacles: frozenset[str]
    receptacle_objects: Mapping[str, frozenset[str]]

    def fits(self, obj: str, recep: str) -> bool:
        target = {"Sink": "SinkBasin", "Bathtub": "BathtubBasin"}.get(recep, recep)
        allowed = self.receptacle_objects.get(target)
        return allowed is None or obj in allowed


@lru_cache(maxsize=1)
def default_facts() -> AffordanceFacts:
    """The project's object facts (``votabench.world.facts``); sinks and bathtubs count as receptacles
    through their basins, as ``put down`` treats them."""
    from votabench.world import facts as f

    return AffordanceFacts(
        pickupable=f.PICKUPABLE,
        openable=f.OPENABLE,
        toggleable=f.TOGGLEABLE,
        sliceable=f.SLICEABLE,
        receptacles=f.RECEPTACLES | frozenset(f.BASIN_PARENT.values()),
        receptacle_objects=f.RECEPTACLE_OBJECTS,
    )


# ------------------------------------------------------------------------------------------ parsing
def parse_step(text: str) -> tuple[str | None, str]:
    """``"pick up the apple"`` -> ``("pick up", "Apple")``; an unknown verb gives ``(None, text)``.

    The executor's prefix dispatch (:func:`votabench.answer.split_step`), read leniently as error
    analysis needs: any case, surrounding spaces, a bare verb (``"Open"``) and ``drop``.
    """
    t = text.strip()
    hit = split_step(t.lower() + " ", (*SKILLS, "drop"))  # the added space lets a bare verb match
    if hit is None:
        return None, t
    verb = hit[0]
    rest = t[len(verb) :].strip()
    rest = re.sub(r"^(?:a|an|the)\s+", "", rest, flags=re.IGNORECASE)
    return verb, _canonical(ithor_name(rest)) if rest else ""


@lru_cache(maxsize=1)
def _known_types() -> dict[str, str]:
    from votabench.world import facts as f

    names = f.RECEPTACLES | f.PICKUPABLE | f.OPENABLE | f.TOGGLEABLE | set(f.WORD_TO_TYPE.values())
    return {n.casefold(): n for n in names}


def _canonical(name: str) -> str:
    """The known type spelled as the facts spell it (lookups are case-insensitive: ``Cd`` is ``CD``)."""
    return _known_types().get(name.casefold(), name)


def _same_place(a: str | None, b: str) -> bool:
    if a is None:
        return False
    return _PLACE_GROUP.get(a, a).casefold() == _PLACE_GROUP.get(b, b).casefold()


_MSG_HOLDING = re.compile(r"^Robot is currently holding (\S+)")
_MSG_NOT_VISIBLE = re.compile(r"^(\S+) is not visible because it is in (\S+)")


# -------------------------------------------------------------------------------------- classifying
@dataclass(frozen=True)
class StepError:
    index: int  # 0-based planner output index; -1 for an episode-level error
    step: str
    category: str
    reason: str


@dataclass
class EpisodeAnalysis:
    episode_id: str
    type_label: str
    success: bool
    errors: list[StepError] = field(default_factory=list)

    @property
    def categories(self) -> set[str]:
        return {e.category for e in self.errors}

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["categories"] = sorted(self.categories, key=CATEGORIES.index)
        return d


@dataclass
class _Tracker:
    """What the successful steps so far did (the initial state is unknown to a record reader)."""

    place: str | None = None
    holding: str | None = None
    opened: set[str] = field(default_factory=set)
    toggled_on: set[str] = field(default_factory=set)
    sliced: set[str] = field(default_factory=set)
    since_change: set[str] = field(default_factory=set)  # successful step texts since the last change
    failures: set[tuple[str, str]] = field(default_factory=set)  # failed (step, message) since a change
    prev: tuple[str | None, str] | None = None  # (verb, object) of the previous successful step

    def apply(self, verb: str | None, obj: str, text: str) -> None:
        if verb == "find":
            self.place = obj
        elif verb == "pick up":
            self.holding = obj
        elif verb in ("put down", "drop"):
            self.holding = None
        elif verb == "open":
            self.opened.add(obj)
        elif verb == "close":
            self.opened.discard(obj)
        elif verb == "turn on":
            self.toggled_on.add(obj)
        elif verb == "turn off":
            self.toggled_on.discard(obj)
        elif verb == "slice":
            self.sliced.add(obj)
        if verb in _STATE_CHANGING:
            self.since_change.clear()
        if verb in _STATE_CHANGING or verb == "find":
            self.failures.clear()  # the world or the agent's place changed: a retry is not a plain repeat
        self.since_change.add(text.strip().lower())
        self.prev = (verb, obj)


def _classify_failure(
    verb: str | None, obj: str, msg: str, tr: _Tracker, facts: AffordanceFacts
) -> tuple[str, str]:
    """Category and reason of one failed step, from its skill, its message and the tracker."""
    not_reach = f"{verb} {obj} while not at it (last find: {tr.place or 'none'})"
    if verb == "find":
        if msg.startswith("Cannot find"):
            return AFFORDANCE, f"no {obj} in the scene"
        return OTHER, msg
    if verb == "pick up":
        if msg.startswith("Cannot find"):
            if obj not in facts.pickupable:
                return AFFORDANCE, f"{obj} cannot be picked up"
            return AFFORDANCE, f"no {obj} in the scene to pick up"
        if m := _MSG_HOLDING.match(msg):
            return DEPENDENCY, f"pick up {obj} while holding {m.group(1)}"
        if m := _MSG_NOT_VISIBLE.match(msg):
            where = m.group(2)
            if where in facts.openable and where not in tr.opened:
                return DEPENDENCY, f"pick up {obj} inside a closed {where} (open it first)"
            return DEPENDENCY, f"pick up {obj} before finding it (it is in {where})"
        if msg.startswith("Robot is not holding any object"):
            return DEPENDENCY, f"pick up {obj} while not at it (last find: {tr.place or 'none'})"
        return OTHER, msg
    if verb in ("put down", "drop"):
        if msg.startswith("Robot is not holding any object"):
            return DEPENDENCY, "put down with an empty hand"
        if m := re.match(r"^Cannot find (\S+)", msg):
            recep = m.group(1)
            if recep not in facts.receptacles:
                return AFFORDANCE, f"{recep} is not a receptacle"
            if recep in facts.openable and recep not in tr.opened:
                return DEPENDENCY, f"put into a closed {recep} (open it first)"
            if tr.holding and not facts.fits(tr.holding, recep):
                return AFFORDANCE, f"{tr.holding} does not fit in {recep}"
            return DEPENDENCY, f"put down on {recep} while not at it"
        return OTHER, msg
    if verb in ("open", "close"):
        if msg.startswith("Cannot find") or obj not in facts.openable:
            if obj not in facts.openable:
                return AFFORDANCE, f"{obj} cannot be {'opened' if verb == 'open' else 'closed'}"
            return AFFORDANCE, f"no {obj} in the scene to {verb}"
        if not _same_place(tr.place, obj):
            return DEPENDENCY, not_reach
        return INEFFICIENT, f"{obj} is already {'open' if verb == 'open' else 'closed'}"
    if verb in ("turn on", "turn off"):
        if msg.startswith("Cannot find") or obj not in facts.toggleable:
            if obj not in facts.toggleable:
                return AFFORDANCE, f"{obj} cannot be turned {verb.split()[1]}"
            return AFFORDANCE, f"no {obj} in the scene to {verb}"
        if not _same_place(tr.place, obj):
            return DEPENDENCY, not_reach
        if verb == "turn on" and obj == "Microwave" and obj in tr.opened:
            return DEPENDENCY, "turn on the microwave with its door open"
        return INEFFICIENT, f"{obj} is already {verb.split()[1]}"
    if verb == "slice":
        if msg.startswith("Cannot find") or obj not in facts.sliceable:
            if obj not in facts.sliceable:
                return AFFORDANCE, f"{obj} cannot be sliced"
            return AFFORDANCE, f"no {obj} in the scene to slice"
        if obj in tr.sliced:
            return INEFFICIENT, f"{obj} is already sliced"
        if not _same_place(tr.place, obj):
            return DEPENDENCY, not_reach
        if "knife" in msg.lower() or not (tr.holding or "").endswith("Knife"):
            return DEPENDENCY, f"slice {obj} without holding a knife"
        return OTHER, msg
    return OTHER, msg or "unrecognised step"


def _classify_success(verb: str | None, obj: str, text: str, tr: _Tracker) -> tuple[str, str] | None:
    """An inefficiency in a step that succeeded, or None."""
    key = text.strip().lower()
    if verb not in _STATE_CHANGING and key in tr.since_change:
        return INEFFICIENT, f"repeated '{text.strip()}' with nothing changed in between"
    if tr.prev is not None:
        pverb, pobj = tr.prev
        if verb == "close" and pverb == "open" and pobj == obj:
            return INEFFICIENT, f"closed {obj} right after opening it"
        if verb in ("put down", "drop") and pverb == "pick up":
            return INEFFICIENT, f"put {pobj} down right where it was picked up"
        if verb == "turn off" and pverb == "turn on" and pobj == obj and obj in _LAMPS:
            return INEFFICIENT, f"turned {obj} off right after turning it on"
    return None


def classify_episode(
    record: EpisodeRecord | Mapping[str, Any], facts: AffordanceFacts | None = None
) -> EpisodeAnalysis:
    """Classify every step of one episode (successful ones too: their inefficiencies are listed)."""
    facts = facts or default_facts()
    rec = as_record(record)
    steps = rec.steps
    out = EpisodeAnalysis(episode_id=rec.episode_id, type_label=type_label(rec), success=rec.success)
    tr = _Tracker()
    for i, step in enumerate(steps):
        text = step.step
        if is_done_step(step):
            break
        verb, obj = parse_step(text)
        if is_invalid_step(step):
            why = step.policy_error or ""
            if verb is None and text.strip() and not why:  # a well-formed output naming no skill
                out.errors.append(
                    StepError(i, text, AFFORDANCE, f"'{text.strip()}' is not one of the 8 skills")
                )
            else:
                out.errors.append(StepError(i, text, OTHER, f"invalid output{': ' + why if why else ''}"))
            continue
        success, msg = step.success, step.message
        if verb is None:
            out.errors.append(StepError(i, text, AFFORDANCE, f"'{text.strip()}' is not one of the 8 skills"))
            continue
        if success:
            found = _classify_success(verb, obj, text, tr)
            if found:
                out.errors.append(StepError(i, text, *found))
            tr.apply(verb, obj, text)
            continue
        key = (text.strip().lower(), msg)
        if key in tr.failures:
            out.errors.append(StepError(i, text, INEFFICIENT, f"repeated a failing step ({msg})"))
            continue
        tr.failures.add(key)
        backend_says = _BACKEND_CATEGORY.get(step.category or "")
        if backend_says:  # the backend saw the true state: trust its classification over the message's
            out.errors.append(StepError(i, text, backend_says, step.reason or msg))
        else:
            out.errors.append(StepError(i, text, *_classify_failure(verb, obj, msg, tr, facts)))
    if out.success:
        return out
    if rec.error:
        out.errors.append(StepError(-1, "", OTHER, f"crashed: {rec.error.splitlines()[0][:200]}"))
    if rec.end_reason == "step_limit":
        out.errors.append(
            StepError(-1, "", INEFFICIENT, f"step limit reached ({MAX_OUTPUTS} outputs without done)")
        )
    if not out.errors:
        goal = rec.goal_failures
        ended_done = bool(steps) and is_done_step(steps[-1])
        why = "done before the goal was met" if ended_done else "goal not met"
        out.errors.append(StepError(-1, "", OTHER, f"{why}{': ' + '; '.join(goal) if goal else ''}"))
    return out


# ------------------------------------------------------------------------------------------ summary
def analyze(
    records: Iterable[EpisodeRecord | Mapping[str, Any]], facts: AffordanceFacts | None = None
) -> dict[str, Any]:
    """The error table of a run: for each kind, how many *failed* episodes show it (one episode may show
    several, as in the paper), how many steps, per type label, and the most common reasons."""
    facts = facts or default_facts()
    failed = [a for a in (classify_episode(r, facts) for r in records) if not a.success]
    episodes_with = {c: sum(c in a.categories for a in failed) for c in CATEGORIES}
    step_counts = Counter(e.category for a in failed for e in a.errors)
    reasons: dict[str, Counter[str]] = {c: Counter() for c in CATEGORIES}
    for a in failed:
        for e in a.errors:
            reasons[e.category][_reason_key(e.reason)] += 1
    by_type: dict[str, dict[str, int]] = {}
    for label in (*LABEL_ORDER, *sorted({a.type_label for a in failed} - set(LABEL_ORDER))):
        of_type = [a for a in failed if a.type_label == label]
        by_type[label] = {
            "n_failed": len(of_type),
            **{c: sum(c in a.categories for a in of_type) for c in CATEGORIES},
        }
    return {
        "n_failed": len(failed),
        "episodes_with": episodes_with,
        "steps": {c: step_counts.get(c, 0) for c in CATEGORIES},
        "by_type": by_type,
        "top_reasons": {c: reasons[c].most_common(8) for c in CATEGORIES},
        "episodes": [a.to_dict() for a in failed],
    }


def _reason_key(reason: str) -> str:
    """Group reasons that differ only in object types: 'pick up Apple while ...' -> 'pick up X while ...'."""
    known = _known_types()
    return re.sub(
        r"\b[A-Z][A-Za-z]+\b", lambda m: "X" if m.group(0).casefold() in known else m.group(0), reason
    )


def markdown_error_table(
    rows: Mapping[str, Any] | Sequence[tuple[str, Mapping[str, Any]]], name: str = "run"
) -> str:
    """The paper's error table: one row per kind, one column per run (failed episodes showing the kind)."""
    runs = [(name, rows)] if isinstance(rows, Mapping) else list(rows)
    lines = ["| | " + " | ".join(n for n, _ in runs) + " |", "|:---|" + "---:|" * len(runs)]
    for c in CATEGORIES:
        lines.append(
            f"| {CATEGORY_TITLES[c]} | " + " | ".join(str(a["episodes_with"][c]) for _, a in runs) + " |"
        )
    lines.append("| Failed episodes | " + " | ".join(str(a["n_failed"]) for _, a in runs) + " |")
    return "\n".join(lines) + "\n"
