"""The ICL prompt's worked example plans, planned when the data is built.

:func:`plan_icl_examples` runs the project's expert on train episodes in the simulator's world; the build
writes the plans to ``icl-examples.json`` beside the episodes, and prompts only format them (a prompt
module that planned them would pull the simulator and the expert into every prompt).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from votabench.data.models import TASK_TYPES, Episode, ExamplePlan, Scene
from votabench.errors import DataIntegrityError
from votabench.vocab import DONE, seed_hash
from votabench.world.expert import solve
from votabench.world.layout import build_world
from votabench.world.rules import Rules

N_ICL_EXAMPLES = 5
ICL_SEED = 0
_CANDIDATES = 50  # train episodes tried per task type before giving up on it


def plan_icl_examples(
    train: Sequence[Episode], scenes: Mapping[int, Scene], n: int = N_ICL_EXAMPLES, seed: int = ICL_SEED
) -> tuple[ExamplePlan, ...]:
    """``n`` example plans of different task types, planned by the expert on ``train`` episodes.

    Deterministic for a given ``seed`` (and simulator version): the task types are taken in the
    benchmark's column order starting at ``seed``; for each, the first train episode with a human-written
    goal (in a seed-dependent order) that the expert solves from the episode's seed-0 layout under the
    reference rules.
    """
    by_type: dict[str, list[Episode]] = {}
    for e in train:
        by_type.setdefault(e.task_type, []).append(e)
    types = [TASK_TYPES[(seed + i) % len(TASK_TYPES)] for i in range(len(TASK_TYPES))]
    rules = Rules.resolve("reference")
    out: list[ExamplePlan] = []
    for i in range(n):
        tt = types[i % len(types)]
        # Human-written goals first: they are what the benchmark's episodes look like.
        candidates = sorted(
            by_type.get(tt, []),
            key=lambda e: (e.instruction_source != "human", seed_hash("icl", seed, e.id)),
        )
        used = {x.episode_id for x in out}
        for e in candidates[:_CANDIDATES]:
            if e.id in used:
                continue
            plan = solve(build_world(e, scenes[e.scene], 0, rules).new_state(rules), e)
            if plan:
                out.append(ExamplePlan(goal=e.instruction, steps=(*plan, DONE), episode_id=e.id))
                break
    if len(out) < n:
        raise DataIntegrityError(
            f"the expert planned only {len(out)} of {n} ICL examples from the train split"
        )
    return tuple(out)
