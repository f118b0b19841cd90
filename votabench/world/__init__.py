"""The symbolic VoTa-Bench world: pure state and rules, no files, no gymnasium, no policies.

Modules, in the order data flows through them:

* :mod:`~votabench.world.facts`: object facts (``facts.json``, derived from the ALFRED/VoTa affordance
  tables): pickupable, openable, toggleable, sliceable, which types fit in which receptacle, the prompt
  vocabulary and the word ↔ iTHOR-name mapping.
* :mod:`~votabench.world.rules`: :class:`Rules`, one flag per ambiguity of the reference evaluator, with
  presets (``"reference"`` is the default).
* :mod:`~votabench.world.state`: :class:`Layout` (static per episode) and :class:`WorldState` (flat
  per-object arrays; ``snapshot()`` is a tuple copy), with the visibility rule (``visible(i)``) and
  ``scene_view(state)`` (what the agent perceives, as data).
* :mod:`~votabench.world.layout`: the seeded initial-layout sampler (``build_world``), plan-consistent for
  valid episodes (with :mod:`~votabench.world.planfit`); it builds through
  :mod:`~votabench.world.builder`, places objects with :mod:`~votabench.world.placement` (shared with
  planfit) and reads description hints with :mod:`~votabench.world.hints` (``place_words.json``);
  :mod:`~votabench.world.goal_guard` keeps every episode from starting with its goal met (rules G1-G2).
* :mod:`~votabench.world.layout_file`: layout files (``world_to_dict`` / ``world_from_dict``).
* :mod:`~votabench.world.skills`: the 8 skills (+ ``drop``) with the reference's parsing, instance choice,
  messages and effects (``execute(state, text) -> Outcome``).
* :mod:`~votabench.world.goals`: goal conditions with ``surface()`` / ``verify(state)`` (``goal_for``).
* :mod:`~votabench.world.describe`: ``describe(state)`` (the state text of ``scene_view``).
* :mod:`~votabench.world.render`: ``render_observation(state, last_step)``, a PIL schematic.
* :mod:`~votabench.world.expert`: the expert planner, ``solve(state, episode)``: a (near-)shortest
  skill plan from a true state to the goal, each step simulated on a copy.

State queries for renderers and analysis (all on :class:`WorldState`): ``place_object()`` (the static
object naming the agent's place, -1 at the start), ``visible_objects()``, ``held`` / ``held_object()``,
``contents(r)``, ``parent(i)``, ``label(i)``, ``tags(i)`` (open/closed, on/off, heated, cooled, cleaned),
``type_of(i)``, ``id_of(i)``, ``visible(i)``, ``last_success`` and ``n_steps``.

The backend over all this is :class:`votabench.backends.symbolic.SymbolicBackend`.
"""

from __future__ import annotations

from typing import Any

_EXPORTS = {
    "Rules": "votabench.world.rules",
    "PRESETS": "votabench.world.rules",
    "WorldState": "votabench.world.state",
    "Layout": "votabench.world.state",
    "build_world": "votabench.world.layout",
    "InitialWorld": "votabench.world.layout",
    "world_to_dict": "votabench.world.layout_file",
    "world_from_dict": "votabench.world.layout_file",
    "execute": "votabench.world.skills",
    "parse_step": "votabench.world.skills",
    "Outcome": "votabench.world.skills",
    "goal_for": "votabench.world.goals",
    "Goal": "votabench.world.goals",
    "describe": "votabench.world.describe",
    "scene_view": "votabench.world.state",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # Lazy, so importing one submodule (render, facts) does not load them all.
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'votabench.world' has no attribute {name!r}")
