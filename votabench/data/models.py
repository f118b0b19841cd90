"""Typed, immutable records of the benchmark's episodes and scenes."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

Split = Literal["seen", "unseen", "train"]
SPLITS: tuple[Split, ...] = ("seen", "unseen", "train")

# ALFRED task type -> the paper's column label, in the paper's column order.
TYPE_LABELS: dict[str, str] = {
    "look_at_obj_in_light": "Examine & Light",
    "pick_and_place_simple": "Pick & Place",
    "pick_and_place_with_movable_recep": "Stack & Place",
    "pick_clean_then_place_in_recep": "Clean & Place",
    "pick_heat_then_place_in_recep": "Heat & Place",
    "pick_cool_then_place_in_recep": "Cool & Place",
}
LABEL_ORDER: tuple[str, ...] = tuple(TYPE_LABELS.values())
TASK_TYPES: tuple[str, ...] = tuple(TYPE_LABELS)

UNSEEN_SCENES: frozenset[int] = frozenset({10, 219, 308, 424})


def room_type(scene: int) -> str:
    """AI2-THOR numbers its scenes by room: 1-30 kitchens, 2xx living rooms, 3xx bedrooms, 4xx bathrooms."""
    if 1 <= scene <= 99:
        return "kitchen"
    return {2: "living_room", 3: "bedroom", 4: "bathroom"}.get(scene // 100, "unknown")


@dataclass(frozen=True, slots=True)
class GoalParams:
    """Goal parameters parsed from the ALFRED task folder name ``<type>-<Object>-<MRecep>-<Parent>-<scene>``.

    ``object`` is the base type (``Potato`` for ``PotatoSliced``) and ``sliced`` says whether the goal
    needs slices. ``parent`` is the target receptacle; for Examine & Light it is None and ``toggle``
    holds the lamp type (``DeskLamp`` or ``FloorLamp``).
    """

    object: str
    sliced: bool = False
    mrecep: str | None = None
    parent: str | None = None
    toggle: str | None = None

    @property
    def object_target(self) -> str:
        """The object name the goal checker matches (with the ``Sliced`` suffix when sliced)."""
        return self.object + ("Sliced" if self.sliced else "")


@dataclass(frozen=True, slots=True)
class Episode:
    """One VoTa-Bench episode: an ALFRED trial with one of its annotations (``repeat_idx``)."""

    id: str  # "<trial_id>#<repeat_idx>", stable across builds
    split: Split
    task_type: str
    type_label: str
    scene: int
    room_type: str
    goal: GoalParams
    instruction: str
    instruction_source: Literal["human", "template"]
    expert_plan: tuple[str, ...]  # upstream NL steps without "done"; empty for train
    expert_length: int | None  # L* = len(expert_plan); None where there is no upstream plan
    trial_id: str
    repeat_idx: int
    task: str  # the upstream task path "<folder>/<trial_id>"
    step_descriptions: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """The episode as plain data (what the built files hold). Built field by field: the fields are
        strings, numbers and tuples of strings (shared, being immutable) and the goal; ``asdict``'s deep
        copy was a tenth of an expert eval (the manifest digests every episode)."""
        out = {name: getattr(self, name) for name in _EPISODE_FIELDS}
        out["goal"] = asdict(self.goal)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Episode:
        d = dict(d)
        d["goal"] = GoalParams(**d["goal"])
        d["expert_plan"] = tuple(d["expert_plan"])
        d["step_descriptions"] = tuple(d.get("step_descriptions", ()))
        return cls(**d)


_EPISODE_FIELDS = tuple(f.name for f in fields(Episode))


@dataclass(frozen=True, slots=True)
class ExamplePlan:
    """A worked example for the ICL prompt: a goal and its complete skill sequence (ending with done)."""

    goal: str
    steps: tuple[str, ...]
    episode_id: str = ""  # the train episode it was planned on

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class ReceptacleInstance:
    """A static receptacle of a scene, with the agent's interaction pose from the scene layout."""

    id: str  # the AI2-THOR object id, e.g. "Cabinet|+00.68|+00.50|-02.20"
    type: str  # the id prefix, e.g. "Cabinet"; "SinkBasin" for "Sink|...|SinkBasin"
    x: float
    z: float
    rotation: float
    horizon: float


@dataclass(frozen=True, slots=True)
class Scene:
    """An AI2-THOR floor plan: which object types it has and its static receptacle instances."""

    number: int
    room_type: str
    seen: bool
    object_types: tuple[str, ...]  # sorted
    receptacles: tuple[ReceptacleInstance, ...] = field(default_factory=tuple)

    @property
    def name(self) -> str:
        return f"FloorPlan{self.number}"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scene:
        d = dict(d)
        d["object_types"] = tuple(d["object_types"])
        d["receptacles"] = tuple(ReceptacleInstance(**r) for r in d["receptacles"])
        return cls(**d)
