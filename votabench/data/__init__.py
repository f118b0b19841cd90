"""Pinned upstream data: download, build and load VoTa-Bench episodes, scenes and the ICL example plans."""

from votabench.data.load import (
    all_scenes,
    ensure_built,
    get_episode,
    load_episodes,
    load_icl_examples,
    load_scene,
)
from votabench.data.models import (
    LABEL_ORDER,
    SPLITS,
    TASK_TYPES,
    TYPE_LABELS,
    Episode,
    ExamplePlan,
    GoalParams,
    ReceptacleInstance,
    Scene,
)

__all__ = [
    "LABEL_ORDER",
    "SPLITS",
    "TASK_TYPES",
    "TYPE_LABELS",
    "Episode",
    "ExamplePlan",
    "GoalParams",
    "ReceptacleInstance",
    "Scene",
    "all_scenes",
    "ensure_built",
    "get_episode",
    "load_episodes",
    "load_icl_examples",
    "load_scene",
]
