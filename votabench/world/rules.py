"""Rule flags: one named decision for each behaviour the reference evaluator leaves open (semantics.md §6).

``Rules()`` (the ``"reference"`` preset) reproduces the reference evaluator as closely as a symbolic world
can; the other presets change single decisions. docs/semantics.md gives the reason for every default.
A spec string selects a preset and overrides fields: ``"reference"``, ``"strict"``,
``"reference:slice_requires_knife=true,nested_containment=true"``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

from votabench.vocab import parse_bool


@dataclass(frozen=True, slots=True)
class Rules:
    # I.1 L in PL: "executed" = executed non-`done` steps (invalid ones included); "outputs" = every
    # planner output, `done` included.
    pl_length: Literal["executed", "outputs"] = "executed"
    # I.2 VoTa never checks for a knife before slicing.
    slice_requires_knife: bool = False
    # I.3 ALFRED's expert always closes the microwave before turning it on; THOR 2.1.0 is undetermined.
    microwave_requires_closed: bool = True
    # I.4 "in receptacle r" counts direct containment only (an apple on a plate is not "in" the table).
    nested_containment: bool = False
    # I.5 the lamp of Examine & Light is visible iff it is at the agent's place ("place"), or anywhere
    # in the room ("room").
    lamp_visibility: Literal["place", "room"] = "place"
    # I.6 initial layouts of valid episodes agree with their upstream expert plans ("plan") or are
    # sampled freely ("free", as for train episodes).
    initial_state: Literal["plan", "free"] = "plan"
    # I.7 an exception on the very first step: the reference drops the episode from the SR denominator
    # ("drop"); "fail" counts it as a failure. The backend only flags it; the session applies this.
    first_step_exception: Literal["drop", "fail"] = "drop"
    # B.3 after an exception the reference repeats the previous step's feedback ("stale"); "error"
    # shows `failed because <message>` instead. The observation is the current state either way.
    exception_feedback: Literal["stale", "error"] = "stale"
    # C.2 the reference's parser raises on an empty bracketed value (`Action: []`) or a null answer, and
    # the episode leaves its results. "regen": treat the value as missing (the regen follow-up) and go on;
    # "drop": end the episode there, as the reference does. Both mark it `dropped_by_reference`.
    empty_brackets: Literal["regen", "drop"] = "regen"
    # I.10 a failed put on a receptacle whose message is longer than 16 characters drops the object and
    # reports success, as the reference does.
    drop_fallback: bool = True
    # D.3 a put succeeds only if ALFRED's receptacle table allows the held type.
    put_requires_fit: bool = True

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def resolve(cls, spec: str | Rules | dict[str, Any] | None) -> Rules:
        """A Rules from a preset name, ``"preset:key=value,..."``, a dict of fields, or a Rules."""
        if spec is None:
            return REFERENCE
        if isinstance(spec, Rules):
            return spec
        if isinstance(spec, dict):
            return _with(REFERENCE, spec)
        name, _, over = spec.partition(":")
        name = name.strip() or "reference"
        if name not in PRESETS:
            raise ValueError(f"unknown rules preset {name!r}; choose one of {', '.join(PRESETS)}")
        base = PRESETS[name]
        if not over.strip():
            return base
        pairs: dict[str, Any] = {}
        for item in over.split(","):
            key, eq, value = item.partition("=")
            if not eq:
                raise ValueError(f"rules override {item!r} is not key=value")
            pairs[key.strip()] = value.strip()
        return _with(base, pairs)

    def name(self) -> str:
        """The preset this equals, or ``reference:<differences>``."""
        for n, p in PRESETS.items():
            if p == self:
                return n
        diff = [
            f"{f.name}={getattr(self, f.name)}"
            for f in fields(self)
            if getattr(self, f.name) != getattr(REFERENCE, f.name)
        ]
        return "reference:" + ",".join(diff)


_CHOICES: dict[str, tuple[str, ...]] = {
    "pl_length": ("executed", "outputs"),
    "lamp_visibility": ("place", "room"),
    "initial_state": ("plan", "free"),
    "first_step_exception": ("drop", "fail"),
    "exception_feedback": ("stale", "error"),
    "empty_brackets": ("regen", "drop"),
}


def _with(base: Rules, pairs: dict[str, Any]) -> Rules:
    known = {f.name: f for f in fields(Rules)}
    out: dict[str, Any] = {}
    for key, value in pairs.items():
        if key in FLAGS_RETIRED:
            raise ValueError(f"rule {key!r} was removed: {FLAGS_RETIRED[key]}")
        if key not in known:
            raise ValueError(f"unknown rule {key!r}; rules are {', '.join(known)}")
        if key in _CHOICES:
            if value not in _CHOICES[key]:
                raise ValueError(f"rule {key}={value!r}: choose one of {', '.join(_CHOICES[key])}")
            out[key] = value
        else:
            try:
                out[key] = parse_bool(value)
            except ValueError:
                raise ValueError(f"rule {key}={value!r} must be true or false") from None
    return replace(base, **out)


REFERENCE = Rules()

# Flags added after rows were published, with the value that gives the behaviour from before the flag
# existed: a row recorded without the flag was produced with that value (``leaderboard verify`` reads it).
FLAGS_SINCE: dict[str, Any] = {"empty_brackets": "regen"}
# Flags removed after rows were published, and why: none ever changed what a run did (one had a single
# legal value, one was read by nothing), so ``leaderboard verify`` ignores them in a row's recorded flags.
FLAGS_RETIRED: dict[str, str] = {
    "object_list_order": "the Object List is always sorted, the only reproducible order",
    "remap_calls": "nothing read it; the model policies' option parse_retries (0 = none) sets the follow-ups",
}
PRESETS: dict[str, Rules] = {
    "reference": REFERENCE,
    # Closer to ALFRED/ALFWorld's physical preconditions: a knife is needed, nested contents count,
    # and a crashed first step is a failure instead of leaving the denominator.
    "strict": Rules(
        slice_requires_knife=True,
        nested_containment=True,
        first_step_exception="fail",
        exception_feedback="error",
    ),
    # Train episodes and ablations: layouts sampled without looking at the upstream plan.
    "free": Rules(initial_state="free"),
}
