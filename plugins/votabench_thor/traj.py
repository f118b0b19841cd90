"""ALFRED's per-trial ``traj_data.json``: the initial scene state the pinned VoTa-Bench files lack (§A).

The files come from ALFRED's ``json_2.1.0`` release, laid out as ``<split>/<task>/traj_data.json`` under
``alfred_data=DIR`` or ``$VOTABENCH_ALFRED_DATA``. Every problem is one line that says what to get.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from votabench.errors import VotabenchError

if TYPE_CHECKING:
    from votabench.data.models import Episode

ALFRED_DATA_ENV = "VOTABENCH_ALFRED_DATA"
SPLIT_DIRS = {"seen": "valid_seen", "unseen": "valid_unseen", "train": "train"}


class AI2ThorUnavailableError(VotabenchError):
    """ai2thor or ALFRED's traj_data is missing; the message says what to install or download."""


def traj_data_path(episode: Episode, alfred_data: Path) -> Path:
    return alfred_data / SPLIT_DIRS[episode.split] / episode.task / "traj_data.json"


def load_traj_data(episode: Episode, alfred_data: Path | str | None) -> dict[str, Any]:
    """The episode's ``traj_data.json``, checked for the scene fields the restore needs."""
    root = alfred_data or os.environ.get(ALFRED_DATA_ENV)
    if not root:
        raise AI2ThorUnavailableError(
            "the ai2thor backend needs ALFRED's traj_data (json_2.1.0) for the initial object poses: "
            f"download ALFRED's json_2.1.0 and pass alfred_data=DIR or set {ALFRED_DATA_ENV}=DIR"
        )
    p = traj_data_path(episode, Path(root).expanduser())
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise AI2ThorUnavailableError(
            f"missing traj_data for episode {episode.id}: expected {p} (ALFRED json_2.1.0 layout "
            f"<split>/<task>/traj_data.json under {ALFRED_DATA_ENV})"
        ) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise AI2ThorUnavailableError(f"{p}: not valid JSON ({e}); re-download ALFRED's json_2.1.0") from None
    scene = data.get("scene") if isinstance(data, dict) else None
    if (
        not isinstance(data, dict)
        or not isinstance(scene, dict)
        or not all(k in scene for k in ("object_poses", "init_action"))
    ):
        raise AI2ThorUnavailableError(f"{p}: expected a 'scene' with 'object_poses' and 'init_action'")
    if not isinstance(scene["init_action"], dict) or "action" not in scene["init_action"]:
        raise AI2ThorUnavailableError(f"{p}: 'scene.init_action' must be an action object with an 'action'")
    return data
