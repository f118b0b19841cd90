"""What a checkpoint records about the prompts it was trained on, so that it is evaluated the same way.

``votabench.json`` beside the weights (final model and every ``checkpoint-N``) holds ``prompt_mode``
(``sft``, ``icl`` or ``zero-shot``: the built-in planner template the training prompts were made with)
and ``observation`` (``image`` when the planner prompts carry images, else ``text``; the collector's own
setting when the data has its ``collect/manifest.json``). The ``hf`` policy and ``votabench eval`` use
them where the user gives no ``--prompt-mode`` / ``--observation``. No ML framework here.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from typing import Any

from votabench.policies.prompts import MODES, PLANNER_PLACEHOLDERS, builtin_template
from votabench.vocab import OBSERVATION_MODES
from votabench_d2po.format import count_image_parts, message_text

CHECKPOINT_FILE = "votabench.json"
SCHEMA = "votabench.checkpoint/1"
SAMPLE = 50  # planner rows looked at to tell the prompt mode


@cache
def _template_pattern(mode: str) -> re.Pattern[str]:
    """The built-in template as a regex: its fixed text literally, each placeholder as any text."""
    text = builtin_template(mode)
    parts = re.split(r"\{(?:" + "|".join(PLANNER_PLACEHOLDERS) + r")\}", text)
    return re.compile(".*?".join(re.escape(p) for p in parts), re.S)


def prompt_mode_of(text: str) -> str | None:
    """The built-in planner template ``text`` was filled from (``sft``, ``icl``, ``zero-shot``), or None."""
    for mode in MODES:
        if _template_pattern(mode).fullmatch(text.strip()) or _template_pattern(mode).fullmatch(text):
            return mode
    return None


def _planner_prompt(row: dict[str, Any]) -> list[dict[str, Any]] | None:
    """The prompt messages of an SFT row or an action pair (state pairs have no planner prompt)."""
    if "messages" in row:
        messages: list[dict[str, Any]] = row["messages"][:-1]
        return messages
    if row.get("kind", "action") == "action":
        return row.get("prompt")
    return None


def data_settings(rows: Sequence[Any], data: str | Path) -> dict[str, str]:
    """``prompt_mode`` and ``observation`` of training rows (``Row`` objects or dicts), those it can tell."""
    modes: Counter[str] = Counter()
    with_images = seen = 0
    for r in rows:
        row = getattr(r, "data", r)
        prompt = _planner_prompt(row)
        if not prompt:
            continue
        seen += 1
        with_images += count_image_parts(prompt) > 0
        user = [m for m in prompt if m.get("role") == "user"]
        mode = prompt_mode_of(message_text(user[-1:])) if user else None
        modes[mode or "?"] += 1
        if seen >= SAMPLE:
            break
    out: dict[str, str] = {}
    if modes and modes.most_common(1)[0][0] != "?":
        out["prompt_mode"] = modes.most_common(1)[0][0]
    data = Path(data)
    observation = _collected_observation(data if data.is_dir() else data.parent)
    if observation is None and seen:
        observation = "image" if with_images else "text"
    if observation is not None:
        out["observation"] = observation
    return out


def _collected_observation(data: Path) -> str | None:
    """The observation mode the collector ran with, from ``DATA/collect/manifest.json`` if there is one."""
    try:
        manifest = json.loads((data / "collect" / "manifest.json").read_text())
        obs = manifest["config"]["observation"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return obs if obs in OBSERVATION_MODES else None


def read_checkpoint_meta(path: str | Path) -> dict[str, Any]:
    try:
        info = json.loads((Path(path) / CHECKPOINT_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


def checkpoint_meta(settings: dict[str, str], base_model: str | Path, method: str) -> dict[str, Any]:
    """The ``votabench.json`` of a checkpoint. Settings the data does not tell are inherited from the base
    model's own ``votabench.json`` (a D²PO run from an SFT checkpoint keeps the SFT prompt mode)."""
    base = read_checkpoint_meta(base_model)
    meta: dict[str, Any] = {"schema": SCHEMA, "method": method, "base_model": str(Path(base_model).resolve())}
    for key in ("prompt_mode", "observation"):
        value = settings.get(key) or base.get(key)
        if isinstance(value, str):
            meta[key] = value
    return meta
